"""Hosting many agents on one computer (prints figures, asserts nothing).

* **A hosted agent's cost per control step**: a group of K agents (``vtube_agent.hosting``)
  in a wide tube, each period one own pose per agent, one ``/vtube/poses`` frame and one
  step of the group; microseconds per agent and step, K = 1, 5, 25, 100.
* **The real-loop batch**: wall time against simulated time for the harshest campaign loop
  (50 Hz, 30 ms, 0.25 s lag, 5 mm, 10 % dropout, 1 s start spread), 60 agents hosted 1, 15
  and 60 per process, and 1000 agents in one process over a short flight.
* ``--live``: ``vtube-launch`` on this machine, 20, 60 and 100 agents, N per process: CPU
  of all vtube processes, control period p99, stamp-to-command p99, whole-flight min pair
  and walls on ground truth, completion against the batch's ideal run, and how evenly the
  sim ran (the gaps between its ground-truth frames). These are the figures of
  docs/speed.md's hosting table.
* ``--idle``: the floor under those figures. The same graph with every agent up and
  waiting for go: each still takes its own pose and every ``/vtube/poses`` frame, publishes
  a hover command every period and its diagnostics, and the sim and the recorder do all
  they do in flight, but no agent estimates, plans or guards. CPU of each vtube process
  over ``IDLE_WINDOW`` seconds.

    .venv/bin/python test/bench/bench_hosting.py [--live] [--sizes 20 60 100] [--keep DIR]
    .venv/bin/python test/bench/bench_hosting.py --idle [--sizes 100] [--no-agent-poses]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from vtube_agent.agent_core import AgentCore
from vtube_agent.hosting import AgentGroup, warm_up
from vtube_analysis.bag import read_trajectories
from vtube_bringup.supervisor import cpu_time, stat_fields
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.settings import AgentSettings
from vtube_sim.batch import simulate
from vtube_sim.campaign import HARSHEST, LOOPS, _told

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # test/: procs
from procs import children  # noqa: E402

#: Agents per process for each live size (two processes' worth of agents per core).
LIVE_HOSTING = {20: 5, 60: 15, 100: 25}
#: How long the idle graph is measured, once every agent waits for go [s].
IDLE_WINDOW = 20.0
#: How long the idle graph may take to come up [s].
IDLE_STARTUP = 120.0


def wide(n: int, path: Path) -> Path:
    """``n`` agents (r_s 0.4 m, r_a 0.8 m, 1 m/s) on a grid 1 m apart behind x = 0 in a
    10 m wide straight tube 20 m long, parking in a widening exit area past it (up to 119
    agents; more fly on)."""
    cols = 8
    positions = [[-0.6 - 1.0 * (i // cols), -3.5 + 1.0 * (i % cols)] for i in range(n)]
    back = min(p[0] for p in positions) - 0.8
    data = {
        "tube": {"left": [[back, 5.0], [20.0, 5.0]], "right": [[back, -5.0], [20.0, -5.0]]},
        "agents": {"safety_radius": 0.4, "avoidance_radius": 0.8, "max_speed": 1.0,
                   "positions": positions},
        "sim": {"dt": 0.002, "duration": 150.0}}
    if n <= 119:
        data["exit"] = {"polygon": [[20.0, 5.0], [20.0, -5.0], [40.0, -12.0], [40.0, 12.0]]}
    path.write_text(yaml.safe_dump(data))
    return path


def hosted_cost(k: int, periods: int = 300) -> float:
    """Microseconds per agent and control step for a group of ``k`` agents."""
    with tempfile.TemporaryDirectory() as tmp:
        sc = load_scenario(wide(max(k, 2), Path(tmp) / "s.yaml"))
    told = AgentSettings(response_time=0.25, latency_bound=0.03)
    cores = [AgentCore(f"agent_{i}", 1.0, sc.safety_radius, sc.avoidance_radius, told)
             for i in range(k)]
    for c in cores:
        c.set_tube(sc.tube, sc.exit_area)
    group = AgentGroup(cores)
    pos = sc.positions[:k].copy()
    rng = np.random.default_rng(0)
    elapsed = 0.0
    for step in range(periods):
        t = 0.02 * step
        frame = pos + rng.normal(0.0, 0.005, pos.shape)
        begin = time.perf_counter()
        for i, c in enumerate(cores):
            c.on_own_pose(frame[i], 0.0, "world", 0.03, t)
        group.on_pose_frame(frame, "world", 0.03, t)
        steps = group.step(t)
        if step >= 20:  # after the first tracks have formed
            elapsed += time.perf_counter() - begin
        pos += 0.02 * np.array([s.velocity for s in steps])
    return elapsed / (periods - 20) / k * 1e6


def batch_speed(n: int, per_process: int, duration: float | None = None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        sc = load_scenario(wide(n, Path(tmp) / "s.yaml"))
        loop = {**LOOPS[HARSHEST], "agents_per_process": per_process}
        sc = replace(sc, agent=replace(sc.agent, **_told(LOOPS[HARSHEST])))
        begin = time.perf_counter()
        summary = simulate(sc, Path(tmp) / "run", progress=False,
                           loop=replace(sc.sim, **loop, **(
                               {"duration": duration} if duration else {})))
        wall = time.perf_counter() - begin
    return {"wall": wall, "simulated": summary["duration"], "summary": summary}


def first_motion_delays(bag: Path, truth) -> np.ndarray:
    """Per agent, from the recorder's first non-zero command to its vehicle's first motion
    on ground truth (``truth``: the bag's ``read_trajectories``) [s] (a vehicle that starts
    late did not get its commands)."""
    from rosbags.highlevel import AnyReader

    from vtube_analysis.bag import typestore

    first: dict[str, float] = {}
    with AnyReader([bag], default_typestore=typestore()) as reader:
        start = reader.start_time * 1e-9
        conns = [c for c in reader.connections if c.topic.endswith("/cmd_vel")]
        for conn, t, raw in reader.messages(connections=conns):
            name = conn.topic.split("/")[1]
            if name not in first:
                m = reader.deserialize(raw, conn.msgtype)
                if m.linear.x != 0.0 or m.linear.y != 0.0:
                    first[name] = t * 1e-9 - start
    delays = []
    for name in truth.names:
        p = truth.positions[name]
        moved = np.flatnonzero(np.hypot(*(p - p[0]).T) > 1e-4)
        if name in first and moved.size:
            delays.append(truth.times[name][moved[0]] + truth.t0 - start - first[name])
    return np.array(delays)


def live(n: int, keep: Path | None = None, agent_nice: int | None = None,
         agent_poses: bool = True, flight_log: bool = False, overrides=()) -> None:
    """One live run of ``n`` agents; its scenario, bags, logs and summaries go in
    ``keep / f"live{n}"`` if given (a run that comes inside can be examined), else in a
    temporary folder."""
    from vtube_bringup.launch import AGENT_NICE, Options, run

    agent_nice = AGENT_NICE if agent_nice is None else agent_nice
    per = LIVE_HOSTING.get(n, 25)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) if keep is None else keep / f"live{n}"
        folder.mkdir(parents=True, exist_ok=keep is None)
        path = wide(n, folder / f"wide{n}.yaml")
        ideal = simulate(load_scenario(path), folder / "ideal", progress=False)
        code, summary = run(path, folder / "live",
                            Options(progress=False, agents_per_process=per,
                                    agent_nice=agent_nice, agent_poses=agent_poses,
                                    flight_log=flight_log, overrides=tuple(overrides)))
        (folder / "summary.json").write_text(json.dumps(summary, default=str))
        # How evenly the world ran: the gaps between the sim's ground-truth frames.
        truth = read_trajectories(folder / "live" / "bag")
        frames = np.diff(truth.times[truth.names[0]])
        starts = first_motion_delays(folder / "live" / "bag", truth)
    usage = summary["process_usage"]
    cpu = sum(v["cpu_percent"] for v in usage.values())
    diags = summary["agent_diagnostics"].values()
    p99 = max(float(d["control_period_p99_ms"]) for d in diags)
    lat = max(float(d["stamp_to_command_p99_ms"]) for d in diags)
    r_s = summary["safety_radius"]
    done = summary.get("rest_time") or summary["completion_time"]
    ideal_done = ideal.get("rest_time") or ideal["completion_time"]
    print(f"  {n:4d} agents, {n // per} processes x {per}: exit {code}, all vtube processes "
          f"{cpu:.0f} % CPU (of 200 %), period p99 {p99:.1f} ms (worst agent), "
          f"stamp->command p99 {lat:.1f} ms, whole-flight min pair "
          f"{summary['flight_min_pair_distance'] / (2 * r_s):.3f} x 2 r_s, walls "
          f"{summary['flight_min_boundary_distance'] / r_s:.3f} x r_s, samples inside "
          f"{summary['flight_pair_violation_samples']}/"
          f"{summary['flight_boundary_violation_samples']}, parked {summary['parked']}/{n}, "
          f"at rest {done} s against {ideal_done} s in the batch's ideal run "
          f"({(done or np.nan) / ideal_done:.2f} x)", flush=True)
    by_kind: dict = {}
    for name, v in usage.items():
        kind = "agent containers" if name.startswith("agent") else name
        by_kind[kind] = by_kind.get(kind, 0.0) + v["cpu_percent"]
    print(f"        the sim's ground-truth frames: median {np.median(frames) * 1e3:.1f} ms "
          f"apart, {int((frames > 0.05).sum())} gaps over 50 ms, {int((frames > 0.1).sum())} "
          f"over 100 ms, the longest {frames.max() * 1e3:.0f} ms; from an agent's first "
          f"command to its vehicle's first motion at most {starts.max() * 1e3:.0f} ms",
          flush=True)
    print("        CPU by process: " + ", ".join(f"{k} {v:.0f} %" for k, v in by_kind.items()),
          flush=True)


def _children_cpu(pid: int) -> dict[int, tuple[str, float]]:
    """Each child process of ``pid``: its kind (the module it runs) and CPU time so far [s],
    from /proc."""
    kinds = {"-m vtube_bringup.recorder ": "recorder", "-m vtube_sim.sim_node ": "sim",
             "-m vtube_tube_server.node ": "tube_server"}
    out = {}
    for child, cmd in children(pid):
        if (fields := stat_fields(child)) is not None:
            kind = next((k for m, k in kinds.items() if m in cmd), "agent containers")
            out[child] = (kind, cpu_time(fields))
    return out


def idle(n: int, agent_poses: bool = True, overrides=()) -> None:
    """The graph of a live run of ``n`` agents (hosted as in :func:`live`), every agent up
    and waiting for go: CPU of each vtube process over :data:`IDLE_WINDOW`."""
    import rclpy

    from vtube_bringup.monitor import Monitor
    from vtube_msgs_py.node_support import make_executor, step_nodes

    per = LIVE_HOSTING.get(n, 25)
    with tempfile.TemporaryDirectory() as tmp:
        path = wide(n, Path(tmp) / f"wide{n}.yaml")
        cmd = [sys.executable, "-m", "vtube_bringup.launch", str(path), "--out",
               str(Path(tmp) / "run"), "--no-autostart", "--quiet", "--agents-per-process",
               str(per), *([] if agent_poses else ["--no-agent-poses"]),
               *[f"--set={o}" for o in overrides]]
        launcher = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                    text=True)
        domain = None
        for line in launcher.stderr:
            if (found := re.search(r"ROS_DOMAIN_ID=(\d+)", line)) is not None:
                domain = int(found.group(1))
                break
        threading.Thread(target=launcher.stderr.read, daemon=True).start()
        if domain is None:
            raise RuntimeError(f"vtube-launch ended with {launcher.wait()} before it started")
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        rclpy.init(args=[], domain_id=domain)
        monitor = Monitor(load_scenario(path))
        spinner = make_executor("events")
        spinner.add_node(monitor)
        begin = time.monotonic()
        try:
            while not monitor.ready():
                if time.monotonic() - begin > IDLE_STARTUP or launcher.poll() is not None:
                    raise RuntimeError(f"{n} agents not waiting for go after "
                                       f"{time.monotonic() - begin:.0f} s")
                step_nodes(spinner, [monitor], max_wait=0.1)
            up = time.monotonic() - begin
            before, at = _children_cpu(launcher.pid), time.monotonic()
            time.sleep(IDLE_WINDOW)
            after, wall = _children_cpu(launcher.pid), time.monotonic() - at
        finally:
            monitor.destroy_node()
            rclpy.try_shutdown()
            launcher.send_signal(signal.SIGINT)
            try:
                launcher.wait(60.0)
            except subprocess.TimeoutExpired:
                launcher.kill()
    by_kind: dict = {}
    for pid, (kind, cpu) in after.items():
        if pid in before:
            by_kind[kind] = by_kind.get(kind, 0.0) + 100.0 * (cpu - before[pid][1]) / wall
    print(f"  {n:4d} agents, {n // per} processes x {per}, waiting for go (up after "
          f"{up:.1f} s): all vtube processes {sum(by_kind.values()):.0f} % CPU (of "
          f"{100 * os.cpu_count()} %); " + ", ".join(f"{k} {v:.0f} %"
                                                     for k, v in sorted(by_kind.items())),
          flush=True)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--live", action="store_true", help="also fly live (minutes)")
    parser.add_argument("--sizes", nargs="+", type=int, default=[20, 60, 100])
    parser.add_argument("--live-only", action="store_true", help="only the live runs")
    parser.add_argument("--idle", action="store_true",
                        help="only the idle graphs: every agent up and waiting for go")
    parser.add_argument("--keep", type=Path, metavar="DIR",
                        help="keep each live run in DIR/liveN (a new folder)")
    parser.add_argument("--agent-nice", type=int, metavar="N",
                        help="live runs: vtube-launch --agent-nice N (default: its default)")
    parser.add_argument("--no-agent-poses", action="store_true",
                        help="live and idle runs: vtube-launch --no-agent-poses")
    parser.add_argument("--flight-log", action="store_true",
                        help="live runs: vtube-launch --flight-log (with --keep, the agents' "
                             "flight logs stay in DIR/liveN/live/logs)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="live and idle runs: vtube-launch --set SECTION.KEY=VALUE")
    args = parser.parse_args()
    if args.keep is not None and any((args.keep / f"live{n}").exists() for n in args.sizes):
        parser.error(f"--keep: {args.keep} already holds a live run; give a new folder")
    warm_up()
    if args.idle:
        print(f"idle on this machine (vtube-launch --no-autostart, {IDLE_WINDOW:g} s):")
        for n in args.sizes:
            idle(n, not args.no_agent_poses, args.set)
        return
    if args.live_only:
        print("live on this machine (vtube-launch, N per process):")
        for n in args.sizes:
            live(n, args.keep, args.agent_nice, not args.no_agent_poses, args.flight_log,
                 args.set)
        return
    print("a hosted agent, per control step (own pose, its share of one frame, one step):")
    for k in (1, 5, 25, 100):
        print(f"  {k:4d} agents in one process: {hosted_cost(k):7.1f} us per agent", flush=True)
    print(f"real-loop batch, {HARSHEST}:")
    for n, per, duration in ((60, 1, None), (60, 15, None), (60, 60, None), (1000, 1000, 5.0)):
        r = batch_speed(n, per, duration)
        print(f"  {n:4d} agents, {per:4d} per process: {r['wall']:6.1f} s wall for "
              f"{r['simulated']:.1f} s simulated ({r['wall'] / r['simulated']:.2f} x real "
              f"time)", flush=True)
    if args.live:
        print("live on this machine (vtube-launch, N per process):")
        for n in args.sizes:
            live(n, args.keep, args.agent_nice, not args.no_agent_poses, args.flight_log,
                 args.set)


if __name__ == "__main__":
    main()
