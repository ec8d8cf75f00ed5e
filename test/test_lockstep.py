"""The sim clock: the lockstep world (no ROS), and a live flight on simulated time against
the batch simulator's flight of the same scenario and loop."""

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from vtube_msgs_py.schedule import Grid, draw_schedule
from vtube_msgs_py.settings import LoopSettings
from vtube_sim.lockstep import GO_SYNC, LockstepWorld, Waits
from vtube_sim.vehicle import make_vehicle

LAUNCH = [sys.executable, "-m", "vtube_bringup.launch"]


def _world(**loop) -> LockstepWorld:
    settings = LoopSettings(control_rate=50.0, mocap_rate=100.0, **loop)
    return LockstepWorld(settings, make_vehicle(settings), [[0.0, 0.0], [5.0, 0.0]], 50.0,
                         [0.0, 0.005], [0.0, 0.0], cmd_timeout=0.2, mocap_rate=100.0)


def _run_until(world: LockstepWorld, t_ns: int, answer=lambda i, t: (1.0, 0.0),
               lazy: bool = False) -> None:
    """Hand out and answer every instant up to ``t_ns`` and step the vehicles there.
    ``lazy``: answer only what the vehicles wait for, so that hand-out goes as far ahead
    as the world lets it."""
    while True:
        world.progress(t_ns)
        asked = world.blocking() if lazy else sorted(world.awaited)
        if not asked:
            if world.next_instant() > t_ns and not world.entered:
                return
            asked = sorted(world.awaited)  # hand-out stands still on the rest
            if not asked:
                continue
        for i, s in asked:
            world.answer(i, s, answer(i, s))


def test_a_grid_names_each_instant_once_in_integer_nanoseconds():
    g = Grid.of(50.0, 0.0123, origin_ns=3 * GO_SYNC)
    assert g.first_from(0) == 3 * GO_SYNC + 12_300_000
    assert g.first_from(3 * GO_SYNC + 12_300_000) == 3 * GO_SYNC + 12_300_000
    assert g.first_from(3 * GO_SYNC + 12_300_001) == 3 * GO_SYNC + 32_300_000


def test_the_world_never_passes_an_instant_whose_command_has_not_come():
    world = _world()
    world.progress()
    assert world.t_ns == 0 and {i for i, _ in world.awaited} == {0}
    for _ in range(5):  # asked again and again, it stays
        world.progress()
        assert world.t_ns == 0 and world.blocking() == [(0, 0)]
    assert not world.answer(0, 1, (1.0, 0.0))  # not this instant's stamp
    assert world.answer(0, 0, (1.0, 0.0))
    assert not world.answer(0, 0, (2.0, 0.0))  # a repeat is not a second answer
    world.progress()
    assert world.t_ns == 5_000_000 and {i for i, _ in world.awaited} == {1}  # agent 1's phase
    # Agent 0's command acts from its instant: 5 ms at 1 m/s.
    assert world.p_ns == 5_000_000
    assert world.state.position[0, 0] == pytest.approx(0.005, abs=1e-12)


def _go(world: LockstepWorld, answer) -> int:
    _run_until(world, 300_000_000, answer)
    go = world.see_go()
    _run_until(world, go, answer)
    assert world.started and world.p_ns == go
    return go


def _answer(i: int, t_ns: int) -> tuple[float, float]:
    return (np.cos(t_ns * 1e-8 + i), np.sin(t_ns * 3e-9 - i))


def test_after_go_hand_out_runs_ahead_of_the_vehicles_and_the_flight_stays_the_same():
    """With frames 30 ms late an instant is handed out while the one before is still
    unanswered; answered late and out of order, the flight is the one answered at once."""
    eager, lazy = _world(latency=0.03, noise_std=0.01), _world(latency=0.03, noise_std=0.01)
    go = _go(eager, _answer)
    assert _go(lazy, _answer) == go
    end = go + 2_000_000_000
    _run_until(eager, end, _answer)
    ahead = 0
    while lazy.p_ns < end or lazy.entered:
        lazy.progress(end)
        ahead = max(ahead, lazy.t_ns - lazy.p_ns)
        handed = sorted(lazy.awaited)
        if len({i for i, _ in handed}) == 2:  # both agents computing at once
            ahead = max(ahead, 1)
        for i, s in lazy.blocking() or handed:
            lazy.answer(i, s, _answer(i, s))
    assert ahead >= 20_000_000  # hand-out was a period and more ahead of the vehicles
    np.testing.assert_array_equal(lazy.state.position, eager.state.position)
    np.testing.assert_array_equal(lazy.state.velocity, eager.state.velocity)
    assert lazy.p_ns == eager.p_ns == end


def test_without_latency_a_frame_captured_between_two_instants_holds_back_the_later():
    """Frames every 10 ms, delivered at once; agents at 0 and 5 ms of each 20 ms. Agent
    1's instant 5 ms after agent 0's delivers no frame captured after agent 0's command
    acts: both are out at once. Agent 0's next one delivers the frame at 10 ms, which
    holds agent 1's command of 5 ms: it waits for it."""
    world = _world()
    go = _go(world, _answer)
    together = []
    while world.p_ns < go + 200_000_000:
        world.progress()
        stamps = sorted(s for _, s in world.awaited)
        for s, later in itertools.pairwise(stamps):
            capture = go + ((s - go) // 10_000_000 + 1) * 10_000_000  # the first after s
            assert capture > later, f"{later} handed out before {s} was answered"
        together += [tuple(stamps)] if len(stamps) == 2 else []
        for i, s in world.blocking():
            world.answer(i, s, _answer(i, s))
    assert (go + 20_000_000, go + 25_000_000) in together


def test_go_takes_effect_at_the_next_whole_second_with_the_batchs_draws():
    world = _world(noise_std=0.01)
    _run_until(world, 1_300_000_000)
    go = world.see_go()
    assert go == 2 * GO_SYNC and world.see_go() == go  # the first go counts
    frames = []
    while world.t_ns < go:
        for i, s in sorted(world.awaited):
            world.answer(i, s, (0.0, 0.0))
        frames = [f for instant in world.progress(go).instants if instant.t_ns == go
                  for f in instant.frames] or frames
    assert world.t_ns == go and world.started and world.origin_ns == go
    # The frame captured at go (no latency: delivered at once) has the batch's first
    # noise draws, and its capture is the batch's time 0.
    (frame,) = frames
    assert frame.capture == 0.0
    expected = draw_schedule(world.loop, 2, 50.0).mocap.normal(0.0, 0.01, (2, 2))
    np.testing.assert_allclose(frame.positions - world.state.position, expected, atol=1e-12)
    # Each agent's instants count from go: its phase after it (agent 0's at go is out).
    assert list(world.next_tick) == [go + 20_000_000, go + 5_000_000]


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


def test_an_agent_is_silent_from_when_the_vehicles_wait_for_it():
    """The deadline's clock: an agent handed an instant ahead of the vehicles, which waited
    for another agent meanwhile, is silent only from when they need its command, not from
    its last answer long before; an agent the vehicles wait for is silent from then on."""
    waits = Waits(2)
    assert not waits.joined(0)
    waits.answered(0, 10.0)
    waits.answered(1, 10.0)
    assert waits.joined(0)
    assert waits.update([(1, 5)], 10.2) == {1: 0.0}
    assert waits.update([(1, 5)], 11.3) == {1: pytest.approx(1.1)}  # past a 1 s timeout
    # Agent 1 is dead; the vehicles move on to agent 0's instant, handed out at 10.1.
    assert waits.update([(0, 7)], 11.35) == {0: 0.0}
    assert waits.update([(0, 7)], 11.6) == {0: pytest.approx(0.25)}
    waits.answered(0, 11.5)  # it answered an instant the vehicles wait for since 11.35
    assert waits.update([(0, 7), (0, 9)], 11.7) == {0: pytest.approx(0.2)}
