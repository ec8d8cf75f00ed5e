"""Where the harshest loop's time goes: each impairment of the harshest campaign loop taken
away in turn (prints a table, asserts nothing).

For each scenario, the batch flies the paper law's ideal loop (the reference), the harshest
loop (50 Hz, 120 Hz mocap, 30 ms, 0.25 s lag, 5 mm noise, 10 % dropout, 1 s start spread,
agents told it), and the harshest loop without one of: the start spread, the dropout, the
noise, the lag (``response_time``, told 0), the latency (told 0), the 50 Hz hold (control
at 1 kHz), and the guard (``agents.guard: false``: for the breakdown only, its safety
figures are printed too). What each takes away from the harshest loop's completion is
what it costs there.

    .venv/bin/python test/bench/bench_pace.py config/lab_park.yaml crowd:60
    .venv/bin/python test/bench/bench_pace.py config/*.yaml --law vtube

A scenario is a file or ``SHAPE:M`` (``vtube_sim.shapes``, M agents; a 60-agent swarm is
hosted 10 a process, as ``bench_liveness.py`` hosts it).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from vtube_msgs_py.scenario import load_scenario, scenario_from_dict
from vtube_sim.campaign import HARSHEST, LOOPS, PAPER_LAW
from vtube_sim.shapes import SHAPES

#: The harshest loop without one impairment: ``sim`` keys over it, and what agents are told.
VARIANTS = {
    "harshest": {},
    "no start spread": {"start_spread": 0.0},
    "no dropout": {"dropout": 0.0},
    "no noise": {"noise_std": 0.0},
    "no lag": {"response_time": 0.0},
    "no latency": {"latency": 0.0},
    "no 50 Hz hold": {"control_rate": 1000.0, "mocap_rate": 1000.0},
    "no guard": {},
}
HOSTING = {60: 10}


def _scenario(spec: str):
    if ":" in spec and not Path(spec).exists():
        shape, m = spec.split(":")
        return scenario_from_dict(SHAPES[shape](m=int(m)), source=spec)
    return load_scenario(spec)


def fly(spec: str, variant: str, law: str | None) -> dict:
    from vtube_sim.batch import simulate

    scenario = _scenario(spec)
    if variant == "ideal":
        loop, told, law = {}, {}, PAPER_LAW
    else:
        loop = {**LOOPS[HARSHEST], **VARIANTS[variant]}
        if scenario.n_agents in HOSTING:
            loop["agents_per_process"] = HOSTING[scenario.n_agents]
        told = {"latency_bound": loop["latency"], "response_time": loop["response_time"]}
        if variant == "no guard":
            told["guard"] = False
    scenario = replace(scenario, agent=replace(scenario.agent, **told))
    with tempfile.TemporaryDirectory() as tmp:
        s = simulate(scenario, Path(tmp) / "run", progress=False, law=law,
                     loop=replace(scenario.sim, **loop), figures=False)
    return {"scenario": spec, "variant": variant, "completion": s["completion_time"],
            "passed": s["passed"], "agents": s["agents"],
            "min_pair": s["min_pair_distance"] / (2 * scenario.safety_radius),
            "inside": s["pair_violation_samples"] + s["boundary_violation_samples"]}


def _fly(args):
    return fly(*args)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="+", help="scenario files or SHAPE:M")
    parser.add_argument("--law", default=None, help="the real loops' law (default: the "
                        "scenario's); the reference is always the paper law's ideal run")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args(argv)
    for spec in args.scenarios:
        if ":" in spec and not Path(spec).exists():
            shape = spec.split(":")[0]
            if shape not in SHAPES:
                parser.error(f"scenario {spec!r}: no file, and no shape {shape!r}")
        elif not Path(spec).exists():
            parser.error(f"scenario {spec!r}: no such file")
    variants = ["ideal", *VARIANTS]
    jobs = [(spec, v, args.law) for spec in args.scenarios for v in variants]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(_fly, jobs))
    by = {(r["scenario"], r["variant"]): r for r in rows}
    for spec in args.scenarios:
        ideal, harsh = by[(spec, "ideal")], by[(spec, "harshest")]
        print(f"\n{spec}: paper law, ideal loop {ideal['completion']} s")
        print(f"  {'loop':18} {'done [s]':>9} {'x ideal':>8} {'costs [s]':>9} {'passed':>7} "
              f"{'min pair':>8} {'inside':>6}")
        for v in VARIANTS:
            r = by[(spec, v)]
            done = r["completion"]
            ratio = done / ideal["completion"] if done and ideal["completion"] else None
            cost = harsh["completion"] - done if done and harsh["completion"] and \
                v != "harshest" else None
            print(f"  {v:18} {done or float('nan'):>9.2f} "
                  f"{ratio if ratio else float('nan'):>8.3f} "
                  f"{cost if cost is not None else float('nan'):>9.2f} "
                  f"{r['passed']:>3}/{r['agents']:<3} {r['min_pair']:>8.3f} {r['inside']:>6}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
