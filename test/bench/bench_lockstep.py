"""Live on the sim clock against the batch: the same scenario and loop flown by
``vtube-batch`` and by ``vtube-launch --clock sim`` (prints figures, asserts nothing).

For each run it prints the largest distance between an agent's true position in the live
flight and in the batch's at the same instant after go (the instants both record: every
0.05 s at 100 Hz records and 120 Hz frames), the achieved real-time factor, and the live
run's safety judged on its ground truth.

    .venv/bin/python test/bench/bench_lockstep.py config/paper_lab.yaml \\
        --loop "50 Hz + 30 ms + 0.25 s + 5 mm + 10 % + 1 s" --busy 2 --rate 0
    .venv/bin/python test/bench/bench_lockstep.py config/paper_sim_park.yaml \\
        --agents-per-process 5 --rate 0 1
    .venv/bin/python test/bench/bench_lockstep.py --wide 100 --agents-per-process 25 \\
        --rate 0 1
    .venv/bin/python test/bench/bench_lockstep.py --wide 100 --agents-per-process 25 \\
        --set sim.common_phase=true --no-agent-poses
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from vtube_analysis.bag import read_trajectories, typestore
from vtube_bringup.launch import Options, apply_overrides, run
from vtube_msgs_py.cdr import decode_clock
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.topics import GO_TIME_TOPIC
from vtube_sim.batch import simulate
from vtube_sim.campaign import LOOPS, _told


def fresh_run(path: Path, out: Path, opts: Options):
    """``vtube_bringup.launch.run`` in a process of its own: the launcher is one run a
    process (its rclpy context, its signal handlers), and a second run in the same process
    ended before go."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(run, (path, out, opts))


def go_time(bag: Path) -> float:
    """The go instant the sim announced, from a live bag [s]."""
    with AnyReader([bag], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == GO_TIME_TOPIC]
        for _, _, raw in reader.messages(connections=conns):
            return decode_clock(raw) * 1e-9
    raise SystemExit(f"{bag}: no {GO_TIME_TOPIC}")


def largest_difference(batch_bag: Path, live_bag: Path) -> tuple[float, int]:
    """The largest distance between live and batch true positions at instants both have
    after go [m], and how many instants were compared."""
    batch, live = read_trajectories(batch_bag), read_trajectories(live_bag)
    go = go_time(live_bag) - live.t0
    worst, count = 0.0, 0
    for name in batch.names:
        # Instants in whole microseconds after go (both are integer nanoseconds).
        tb = np.round(batch.times[name] * 1e6).astype(np.int64)
        tl = np.round((live.times[name] - go) * 1e6).astype(np.int64)
        _, kb, kl = np.intersect1d(tb, tl, assume_unique=True, return_indices=True)
        if len(kb):
            d = np.linalg.norm(batch.positions[name][kb] - live.positions[name][kl], axis=1)
            worst, count = max(worst, float(d.max())), count + len(kb)
    return worst, count


def busy() -> None:
    while True:
        pass


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", type=Path, nargs="?")
    parser.add_argument("--wide", type=int, metavar="N",
                        help="instead of a scenario: N agents in bench_hosting's wide tube")
    parser.add_argument("--loop", choices=list(LOOPS), default="50 Hz",
                        help="a campaign loop (its keys over the scenario's sim section)")
    parser.add_argument("--agents-per-process", type=int, default=1)
    parser.add_argument("--rate", type=float, nargs="+", default=[0.0],
                        help="real-time factors to fly at")
    parser.add_argument("--busy", type=int, default=0, help="busy processes beside the run")
    parser.add_argument("--duration", type=float)
    parser.add_argument("--no-batch", action="store_true",
                        help="fly live only (the real-time factor, not the comparison)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a scenario override for both runs (as vtube-launch --set)")
    parser.add_argument("--no-agent-poses", action="store_true",
                        help="the live recorder leaves the agents' pose topics out")
    parser.add_argument("--lockstep-timeout", type=float, default=3.0,
                        help="as vtube-launch's [s, wall]")
    args = parser.parse_args()
    scratch = tempfile.TemporaryDirectory()
    if args.wide:
        from bench_hosting import wide

        args.scenario = wide(args.wide, Path(scratch.name) / f"wide{args.wide}.yaml")
    elif args.scenario is None:
        parser.error("give a scenario or --wide N")
    loop = {**LOOPS[args.loop], "agents_per_process": args.agents_per_process}
    told = _told(LOOPS[args.loop])
    overrides = tuple([f"sim.{k}={v}" for k, v in loop.items()]
                      + [f"agents.{k}={v}" for k, v in told.items()] + args.set)
    scenario = apply_overrides(load_scenario(args.scenario), overrides)
    hogs = [multiprocessing.Process(target=busy, daemon=True) for _ in range(args.busy)]
    for h in hogs:
        h.start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            duration = args.duration or scenario.duration
            if not args.no_batch:
                simulate(replace(scenario, sim=replace(scenario.sim, duration=duration)),
                         tmp / "batch", progress=False, figures=False)
            for rate in args.rate:
                out = tmp / f"live-{rate:g}"
                code, s = fresh_run(args.scenario, out, Options(
                    progress=False, overrides=overrides, duration=duration,
                    agents_per_process=args.agents_per_process, real_time_factor=rate,
                    agent_poses=not args.no_agent_poses,
                    lockstep_timeout=args.lockstep_timeout))
                if s is None or s.get("go_time") is None:
                    log = (out / "logs" / "sim.log")
                    print(f"rate {rate:g}: no flight (exit {code}); the sim's log ends: "
                          f"{log.read_text()[-500:] if log.exists() else '-'}")
                    continue
                worst, count = (math.nan, 0) if args.no_batch else \
                    largest_difference(tmp / "batch" / "bag", out / "bag")
                r_s = scenario.safety_radius
                extra = "".join(f", {o}" for o in args.set) + \
                    (", no agent poses" if args.no_agent_poses else "")
                print(f"{args.scenario.stem}, {args.loop}{extra}, {scenario.n_agents} agents "
                      f"({args.agents_per_process} a process), {args.busy} busy, rate "
                      f"{rate:g}: live - batch at most {worst * 1e3:.4f} mm over {count} "
                      f"samples; real-time factor {s['real_time_factor']:.2f}; "
                      f"{s['passed']}/{s['agents']} passed; min pair "
                      f"{s['flight_min_pair_distance'] / (2 * r_s):.3f} x 2 r_s, inside "
                      f"{s['flight_pair_violation_samples']} + "
                      f"{s['flight_boundary_violation_samples']}", flush=True)
    finally:
        for h in hogs:
            h.terminate()
    return 0


if __name__ == "__main__":
    sys.exit(main())
