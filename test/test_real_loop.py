"""Campaign cells in the batch simulator: the agents (the node's AgentCore) in real loops,
told the true bounds, judged from the bag by this suite's own distances."""

from dataclasses import replace

import numpy as np
import pytest
from judge import judge_bag

from vtube_msgs_py.scenario import load_scenario
from vtube_sim.batch import simulate
from vtube_sim.campaign import HARSHEST as HARSH
from vtube_sim.campaign import LOOPS

LAB = load_scenario("config/paper_lab.yaml")
PAPER = load_scenario("config/paper_sim.yaml")


def _fly(scenario, loop, out):
    told = replace(scenario.agent, latency_bound=loop.get("latency", 0.0),
                   response_time=loop.get("response_time", 0.0))
    summary = simulate(replace(scenario, agent=told), out, progress=False,
                       loop=replace(scenario.sim, **loop))
    return summary, judge_bag(out / "bag")


@pytest.mark.parametrize("name", [n for n in LOOPS if n != "ideal"])
def test_lab_scenario_is_safe_and_complete_in_every_loop(tmp_path, name):
    summary, (traj, passed, min_pair, min_boundary) = _fly(LAB, LOOPS[name], tmp_path)
    assert passed.all()
    assert min_pair > 2 * LAB.safety_radius
    assert min_boundary > LAB.safety_radius
    assert summary["pair_violation_samples"] == 0 == summary["boundary_violation_samples"]


@pytest.mark.slow
def test_paper_scenario_is_safe_and_complete_in_the_harshest_loop(tmp_path):
    summary, (traj, passed, min_pair, min_boundary) = _fly(PAPER, LOOPS[HARSH], tmp_path)
    assert passed.all()
    assert min_pair > 2 * PAPER.safety_radius
    assert min_boundary > PAPER.safety_radius
    assert summary["completion_time"] < 1.3 * 42.53


@pytest.mark.slow
def test_the_same_loop_without_compensation_is_not_safe(tmp_path):
    """The reason for the compensation: agents told nothing and unguarded, in the harsh
    loop, come inside r_s of the zigzag's legs (judged the same way)."""
    zigzag = load_scenario("config/zigzag.yaml")
    naive = replace(zigzag, agent=replace(zigzag.agent, guard=False))
    simulate(naive, tmp_path, progress=False, loop=replace(zigzag.sim, **LOOPS[HARSH]))
    _, passed, min_pair, min_boundary = judge_bag(tmp_path / "bag")
    assert min_boundary < zigzag.safety_radius


@pytest.mark.slow
def test_poses_that_come_late_make_neighbours_uncertain_not_a_collision(tmp_path):
    """What a starved computer sees: poses 0.3 s old when taken, honestly stamped, agents
    told nothing (latency_bound 0). Carried on their lines, neighbours were believed where
    they no longer were: the paper's start came within 0.42 x 2 r_s in 8 s. A neighbour
    seen late is uncertain by as far as it could have flown (NeighbourTracker): no sample
    inside, and the swarm still moves."""
    park = load_scenario("config/paper_sim_park.yaml")
    loop = {"control_rate": 50.0, "mocap_rate": 120.0, "latency": 0.3, "stamp_delay": 0.0,
            "duration": 8.0}
    simulate(park, tmp_path, progress=False, loop=replace(park.sim, **loop))
    traj, _, min_pair, min_boundary = judge_bag(tmp_path / "bag")
    assert min_pair > 2 * park.safety_radius
    assert min_boundary > park.safety_radius
    moved = max(np.linalg.norm(traj.positions[n][-1] - traj.positions[n][0])
                for n in traj.names)
    assert moved > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("told", [True, False])
def test_a_command_latency_told_is_planned_for_and_untold_comes_inside(tmp_path, told):
    """The harshest loop, and the vehicles act on each command 0.3 s after it is sent (a
    slow link). Agents told it plan each command for the moment it acts: the whole flight
    into the exit area stays apart and inside, and all park. Told nothing, they believed
    each command acted at once, and came inside within the first 6 s (0.985 x 2 r_s, 2.2 s
    after the start): the reason for the setting. (The first 6 s are flown untold; the
    whole flight, 50 s, came to 0.961 x 2 r_s.)"""
    park = load_scenario("config/paper_sim_park.yaml")
    loop = {**LOOPS[HARSH], "command_latency": 0.3, **({} if told else {"duration": 6.0})}
    agent = replace(park.agent, latency_bound=loop["latency"],
                    response_time=loop["response_time"],
                    command_latency=loop["command_latency"] if told else 0.0)
    summary = simulate(replace(park, agent=agent), tmp_path, progress=False,
                       loop=replace(park.sim, **loop), figures=False)
    _, passed, min_pair, min_boundary = judge_bag(tmp_path / "bag")
    inside = summary["flight_pair_violation_samples"] + \
        summary["flight_boundary_violation_samples"]
    if told:
        assert passed.all() and summary["parked"] == park.n_agents
        assert min_pair > 2 * park.safety_radius and min_boundary > park.safety_radius
        assert inside == 0
    else:
        assert inside > 0
