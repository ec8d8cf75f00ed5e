"""Faults in flight: a scenario's faults in the batch simulator, held-up agents that go round
a dead row, runs that end when the living are at rest, and the launcher's news of them
(vtube_sim.faults, vtube_agent.detour, vtube_bringup.launch)."""

import io
import subprocess
from contextlib import redirect_stderr
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from vtube_msgs_py.scenario import faults_from_list, load_scenario
from vtube_sim.batch import simulate
from vtube_sim.faults import Links

#: A tube 8 m wide; the front row of three dies 2 s after go, with room above it (y > 1.7).
ROW = {
    "tube": {"left": [[-2.0, 4.0], [16.0, 4.0]], "right": [[-2.0, -4.0], [16.0, -4.0]]},
    "agents": {"safety_radius": 0.45, "avoidance_radius": 0.9, "max_speed": 1.0,
               "positions": [[4.0, -2.4], [4.0, -0.8], [4.0, 0.8],
                             [2.5, -2.4], [2.5, -0.8], [2.5, 0.8]]},
    "exit": {"polygon": [[16.0, 4.0], [16.0, -4.0], [21.0, -4.0], [21.0, 4.0]]},
    "sim": {"duration": 60.0, "control_rate": 50.0, "mocap_rate": 120.0, "cmd_timeout": 0.2,
            "agents_per_process": 3},
    "faults": [{"agent": f"agent_{i}", "at": 2.0} for i in range(3)],
}


def _fly(tmp_path, name, **agents):
    data = {**ROW, "agents": {**ROW["agents"], **agents}}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return simulate(load_scenario(path), tmp_path / name, progress=False, figures=False)


@pytest.mark.slow
def test_the_living_go_round_a_dead_row_and_the_run_ends_when_they_rest(tmp_path):
    s = _fly(tmp_path, "detour")
    assert s["flight_pair_violation_samples"] == s["flight_boundary_violation_samples"] == 0
    assert s["never_arrived"] == {f"agent_{i}": "dead: its link went down for good at 2 s"
                                  for i in range(3)}
    assert s["parked"] == 3 and s["duration"] < 60.0
    # Without the detour the three behind the row stay there: the run ends once they have
    # rested REST_END, and says why.
    s = _fly(tmp_path, "stuck", held_up_after=0.0)
    assert {n: w for n, w in s["never_arrived"].items() if not w.startswith("dead")} == \
        {f"agent_{i}": "held up" for i in range(3, 6)}
    assert s["duration"] < 15.0


@pytest.mark.slow
def test_a_host_plans_its_held_up_agents_ways_in_turn(tmp_path, monkeypatch):
    """A host plans at most PLANS_PER_STEP ways a step (here 1, for the three held up
    behind the row in one process): each plans in its turn, and all still get round."""
    from vtube_agent import hosting

    calls, most = [0], [0]
    plan, step = hosting.way_round, hosting._detours

    def counted_plan(*args, **kwargs):
        calls[0] += 1
        return plan(*args, **kwargs)

    def counted_step(*args, **kwargs):
        before = calls[0]
        out = step(*args, **kwargs)
        most[0] = max(most[0], calls[0] - before)
        return out

    monkeypatch.setattr(hosting, "PLANS_PER_STEP", 1)
    monkeypatch.setattr(hosting, "way_round", counted_plan)
    monkeypatch.setattr(hosting, "_detours", counted_step)
    s = _fly(tmp_path, "in_turn")
    assert most[0] == 1 and calls[0] >= 3
    assert s["flight_pair_violation_samples"] == s["flight_boundary_violation_samples"] == 0
    assert s["parked"] == 3 and s["duration"] < 60.0


def test_a_link_down_for_a_while_drops_the_commands_of_that_while():
    faults = faults_from_list([{"agent": "a", "at": 1.0, "for": 2.0},
                               {"agent": "b", "at": 3.0}], ("a", "b"))
    scenario = SimpleNamespace(names=("a", "b"), faults=faults)
    links = Links.of(scenario)
    both = np.array([0, 1])
    assert links.up(both, 0.9).tolist() == [True, True]
    assert links.up(both, 1.0).tolist() == [False, True]
    assert links.up(both, 3.0).tolist() == [True, False]
    assert links.dead(3.0).tolist() == [False, True] and not links.dead(2.9).any()
    assert links.what(scenario.names) == {"b": "its link went down for good at 3 s"}


def test_the_launcher_names_a_dead_process_once_and_an_agent_that_is_back():
    from vtube_bringup.launch import _news

    process = subprocess.Popen(["true"])
    process.wait()
    child = SimpleNamespace(name="agent_0+agent_1", process=process, stopping=False)
    sup = SimpleNamespace(children=[child])
    monitor = SimpleNamespace(sim_lost={}, heard={"agent_0", "agent_1"},
                              forget=lambda names: monitor.heard.difference_update(names))
    dead, exited, err = {}, set(), io.StringIO()
    with redirect_stderr(err):
        _news(sup, {child.name: ("agent_0", "agent_1")}, monitor, dead, exited, 3.25)
        _news(sup, {child.name: ("agent_0", "agent_1")}, monitor, dead, exited, 3.5)
    lines = err.getvalue().splitlines()
    assert lines == ["vtube-launch: dead: agent_0, agent_1: its process agent_0+agent_1 "
                     "exited with code 0 at t = 3.250 s; its vehicles stop on their failsafe; "
                     "the flight goes on"]
    assert set(dead) == {"agent_0", "agent_1"} and not monitor.heard
    # The sim names one silent as well: nothing new. Then agent_1 reports again: back.
    monitor.sim_lost = {"agent_0": "the sim hears no command from it"}
    monitor.heard = {"agent_0", "agent_1"}
    with redirect_stderr(err := io.StringIO()):
        _news(sup, {child.name: ("agent_0", "agent_1")}, monitor, dead, exited, 9.0)
    assert err.getvalue().splitlines() == ["vtube-launch: agent_1 is back at t = 9.000 s"]
    assert set(dead) == {"agent_0"}
    # Many at once from the sim: one line per reason, naming them all.
    monitor.sim_lost = {**monitor.sim_lost, **{f"agent_{k}": "the sim declared it dead"
                                               for k in (7, 8, 9)}}
    with redirect_stderr(err := io.StringIO()):
        _news(sup, {child.name: ("agent_0", "agent_1")}, monitor, dead, exited, 9.5)
    assert err.getvalue().splitlines() == ["vtube-launch: dead: agent_7, agent_8, agent_9: "
                                           "the sim declared it dead at t = 9.500 s; the "
                                           "flight goes on"]
