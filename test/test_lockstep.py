"""The sim clock: the lockstep world (no ROS), and a live flight on simulated time against
the batch simulator's flight of the same scenario and loop."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from vtube_msgs_py.schedule import Grid, draw_schedule
from vtube_msgs_py.settings import LoopSettings
from vtube_sim.lockstep import GO_SYNC, LockstepWorld
from vtube_sim.vehicle import make_vehicle

LAUNCH = [sys.executable, "-m", "vtube_bringup.launch"]


def _world(**loop) -> LockstepWorld:
    settings = LoopSettings(control_rate=50.0, mocap_rate=100.0, **loop)
    return LockstepWorld(settings, make_vehicle(settings), [[0.0, 0.0], [5.0, 0.0]], 50.0,
                         [0.0, 0.005], [0.0, 0.0], cmd_timeout=0.2, mocap_rate=100.0)


def _run_until(world: LockstepWorld, t_ns: int, answer=lambda i, t: (1.0, 0.0)) -> None:
    while world.t_ns < t_ns:
        for i in world.waiting():
            world.answer(int(i), world.t_ns, answer(int(i), world.t_ns))
        world.step()
        world.advance(world.next_instant())


def test_a_grid_names_each_instant_once_in_integer_nanoseconds():
    g = Grid.of(50.0, 0.0123, origin_ns=3 * GO_SYNC)
    assert g.first_from(0) == 3 * GO_SYNC + 12_300_000
    assert g.first_from(3 * GO_SYNC + 12_300_000) == 3 * GO_SYNC + 12_300_000
    assert g.first_from(3 * GO_SYNC + 12_300_001) == 3 * GO_SYNC + 32_300_000


def test_the_world_never_passes_an_instant_whose_command_has_not_come():
    world = _world()
    world.advance(world.next_instant())
    assert world.t_ns == 0 and list(world.waiting()) == [0]
    for _ in range(5):  # asked again and again, it stays
        world.step()
        assert world.next_instant() == 0
    assert not world.answer(0, 1, (1.0, 0.0))  # not this instant's stamp
    assert world.answer(0, 0, (1.0, 0.0))
    assert not world.answer(0, 0, (2.0, 0.0))  # a repeat is not a second answer
    world.step()
    world.advance(world.next_instant())
    assert world.t_ns == 5_000_000 and list(world.waiting()) == [1]  # agent 1's phase
    # Agent 0's command acts from its instant: 5 ms at 1 m/s.
    assert world.state.position[0, 0] == pytest.approx(0.005, abs=1e-12)


def test_a_command_acts_from_its_instant_plus_the_command_latency():
    world = _world(command_latency=0.03)
    _run_until(world, 100_000_000)
    # Agent 0 commanded 1 m/s from t = 0, acting from 30 ms: 70 ms of motion by 100 ms.
    assert world.state.position[0, 0] == pytest.approx(0.07, abs=1e-9)


def test_a_dead_agents_vehicle_stops_after_its_failsafe_and_the_world_goes_on():
    world = _world()
    _run_until(world, 40_000_000)
    world.kill(0)
    _run_until(world, 1_000_000_000)  # nobody waits for agent 0 any more
    # It flew its last command (from 20 ms) until cmd_timeout (0.2 s) after it: 0.22 m.
    assert world.state.position[0, 0] == pytest.approx(0.22, abs=1e-9)
    assert world.state.position[1, 0] == pytest.approx(5.0 + 1.0 - 0.005, abs=1e-9)


def test_go_takes_effect_at_the_next_whole_second_with_the_batchs_draws():
    world = _world(noise_std=0.01)
    _run_until(world, 1_300_000_000)
    go = world.see_go()
    assert go == 2 * GO_SYNC and world.see_go() == go  # the first go counts
    frames = []
    while world.t_ns < go:
        for i in world.waiting():
            world.answer(int(i), world.t_ns, (0.0, 0.0))
        world.step()
        frames = world.advance(world.next_instant())
    assert world.t_ns == go and world.started and world.origin_ns == go
    # The frame captured at go (no latency: delivered at once) has the batch's first
    # noise draws, and its capture is the batch's time 0.
    (frame,) = frames
    assert frame.capture == 0.0
    expected = draw_schedule(world.loop, 2, 50.0).mocap.normal(0.0, 0.01, (2, 2))
    np.testing.assert_allclose(frame.positions - world.state.position, expected, atol=1e-12)
    # Each agent's instants count from go: its phase after it.
    assert list(world.next_tick) == [go, go + 5_000_000]


def test_a_common_phase_puts_every_process_on_one_grid_and_leaves_the_other_draws():
    """``common_phase``: one phase for all processes, the same in the batch's schedule and
    the launcher's (one draw of the phase stream); the start times and the world's
    streams are the draws they were."""
    apart = draw_schedule(LoopSettings(control_rate=50.0, start_spread=1.0), 6, 50.0, 2)
    one = draw_schedule(LoopSettings(control_rate=50.0, start_spread=1.0, common_phase=True),
                        6, 50.0, 2)
    assert len(set(apart.phase.tolist())) == 3 and len(set(one.phase.tolist())) == 1
    assert one.phase[0] == apart.phase[0] and 0.0 <= one.phase[0] < 0.02
    np.testing.assert_array_equal(one.start, apart.start)
    assert one.mocap.normal() == apart.mocap.normal()
    with pytest.raises(ValueError, match="common_phase"):
        LoopSettings.from_mapping({"common_phase": "sometimes"}, "sim")


#: The campaign's harshest loop (50 Hz control, 120 Hz mocap 30 ms late, 5 mm of noise,
#: 10 % of samples lost, vehicles with a 0.25 s lag, agents started over 1 s), two agents
#: a process, and what the agents are told.
HARSH = {"control_rate": 50.0, "mocap_rate": 120.0, "latency": 0.03, "response_time": 0.25,
         "noise_std": 0.005, "dropout": 0.1, "start_spread": 1.0, "agents_per_process": 2}
TOLD = {"latency_bound": 0.03, "response_time": 0.25}


@pytest.mark.live
def test_a_live_flight_on_the_sim_clock_is_the_batchs_flight(tmp_path):
    """The lab's four agents in the harshest loop, one of them with its link down for a
    second (a scenario's fault), live through DDS as fast as lockstep allows: at every
    instant after go that both record, every true position is the batch's, to the bit
    (the same instants, draws, inputs and arithmetic)."""
    from bench.bench_lockstep import largest_difference

    from vtube_msgs_py.scenario import load_scenario
    from vtube_sim.batch import simulate

    data = yaml.safe_load(Path("config/paper_lab.yaml").read_text())
    data["agents"].update(TOLD)
    # The batch's vehicles stop on a stale command as the sim's do (its cmd_timeout).
    data["sim"] = {**data["sim"], **HARSH, "duration": 10.0, "cmd_timeout": 0.2}
    data["faults"] = [{"agent": "agent_1", "at": 3.0, "for": 1.0}]
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(data))
    batch = simulate(load_scenario(path), tmp_path / "batch", progress=False, figures=False)
    res = subprocess.run([*LAUNCH, str(path), "--out", str(tmp_path / "live"), "--quiet",
                          "--real-time-factor", "0", "--agents-per-process", "2"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    worst, count = largest_difference(tmp_path / "batch" / "bag", tmp_path / "live" / "bag")
    assert count > 4 * 150
    assert worst == 0.0, f"live - batch: {worst * 1e3:.6f} mm"
    live = json.loads((tmp_path / "live" / "summary.json").read_text())
    assert live["clock"] == "sim" and live["real_time_factor"] > 0
    assert batch["go_time"] == 0.0 and live["go_time"] > 0  # after the first pose
    assert batch["judged_on"] == live["judged_on"] == "ground truth"


@pytest.mark.live
def test_on_the_sim_clock_a_killed_agent_is_declared_dead_and_the_run_goes_on(tmp_path):
    """An agent process killed in flight: the launcher names it at once, the sim waits for
    it no longer than the lockstep timeout and says so in one line, its vehicle stops (its
    failsafe), the others fly on and pass, and the run ends then, not at its duration,
    with the dead agent named in the summary."""
    import os
    import signal
    import threading
    import time

    from procs import children

    from vtube_analysis.bag import read_trajectories

    out = tmp_path / "run"
    proc = subprocess.Popen([*LAUNCH, "config/paper_lab.yaml", "--out", str(out), "--quiet",
                             "--duration", "30", "--lockstep-timeout", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines = []
    threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
    try:
        deadline = time.monotonic() + 120
        while not any("ready after" in x for x in lines) and time.monotonic() < deadline:
            time.sleep(0.2)
        victim = next(pid for pid, cmd in children(proc.pid)
                      if "vtube_agent.node" in cmd and "__node:=agent_2" in cmd)
        time.sleep(4.0)  # let it fly a while first (real time at factor 1)
        os.kill(victim, signal.SIGKILL)
        proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    sim_log = (out / "logs" / "sim.log").read_text()
    dead = [x for x in sim_log.splitlines() if "agent_2 is dead" in x]
    assert len(dead) == 1 and "the run goes on" in dead[0], sim_log[-2000:]
    told = [x for x in lines if x.startswith("vtube-launch: dead: agent_2: its process")]
    assert len(told) == 1 and "exited with code -9 at t = " in told[0], lines
    # The launcher saw the process end no later than the sim (whose time stands still
    # while it waits out its lockstep timeout).
    seen = float(told[0].split(" at t = ")[1].split(" s")[0])
    summary = json.loads((out / "summary.json").read_text())
    # (both print milliseconds: equal instants may differ by the rounding)
    assert seen <= float(dead[0].split(" at t = ")[1].split(" s")[0]) - summary["go_time"] \
        + 1e-3
    assert summary["never_arrived"] == {"agent_2": told[0].split("agent_2: ")[1].split(
        "; its vehicles")[0].join(["dead: ", ""])}
    assert summary["duration"] < 30.0  # ended once the living had passed
    assert summary["crashed"] == ["agent_2"] and summary["clock"] == "sim"
    assert summary["pass_times"]["agent_2"] is None
    assert all(summary["pass_times"][n] is not None for n in ("agent_0", "agent_1", "agent_3"))
    # Its vehicle stood still from its failsafe on, to the end of the record.
    traj = read_trajectories(out / "bag")
    at = float(dead[0].split(" at t = ")[1].split(" s")[0]) - traj.t0
    tail = traj.positions["agent_2"][traj.times["agent_2"] > at + 0.5]
    assert len(tail) > 100 and np.ptp(tail, axis=0).max() < 1e-12
