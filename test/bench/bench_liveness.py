"""Fault-free liveness over generated tubes: does the held-up rule ever jam the living, and
what does it cost? (prints a table, asserts nothing).

Cells: every shape of ``vtube_sim.shapes`` at two swarm sizes (4 to 60 agents), in every
campaign loop (``vtube_sim.campaign.LOOPS``, agents told their loop). Each cell is flown
twice through the batch simulator: with the default held-up rule and with it off
(``agents.held_up_after: 0``). For each: whether every agent arrived and parked, samples
inside ``2 r_s`` or ``r_s`` over the whole flight, completion and rest times, and the cost
of the rule (completion with it over completion without). It prints the worst cell and,
where a cell jammed, who never arrived, why, and in which quadrangle they ended.

    .venv/bin/python test/bench/bench_liveness.py                 # 60 cells, both ways
    .venv/bin/python test/bench/bench_liveness.py --shapes u_turn --loops harshest
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from vtube_msgs_py.scenario import scenario_from_dict
from vtube_sim.campaign import HARSHEST, LOOPS, _told
from vtube_sim.shapes import SHAPES, SIZES

#: The 60-agent crowd is hosted 10 a process.
HOSTING = {60: 10}


def cells(shapes, loops) -> list[tuple]:
    return [(shape, m, loop) for shape in shapes for m in SIZES[shape] for loop in loops]


def fly(shape: str, m: int, loop_name: str, rule: bool) -> dict:
    """One flight of a generated cell; its figures."""
    from vtube_analysis.bag import read_trajectories
    from vtube_sim.batch import simulate

    data = SHAPES[shape](m=m)
    if not rule:
        data["agents"]["held_up_after"] = 0.0
    scenario = scenario_from_dict(data, source=f"{shape}-{m}")
    loop = dict(LOOPS[loop_name])
    if loop and m in HOSTING:
        loop["agents_per_process"] = HOSTING[m]
    scenario = replace(scenario, agent=replace(scenario.agent, **_told(LOOPS[loop_name])))
    begin = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        s = simulate(scenario, Path(tmp) / "run", progress=False,
                     loop=replace(scenario.sim, **loop), figures=False)
        ended = {}
        if s["never_arrived"]:
            traj = read_trajectories(Path(tmp) / "run" / "bag")
            for name in s["never_arrived"]:
                last = np.asarray(traj.positions[name][-1])[None]
                ended[name] = int(scenario.tube.locate(last)[0])
    r_s = scenario.safety_radius
    return {"shape": shape, "agents": m, "loop": loop_name, "rule": rule,
            "passed": s["passed"], "parked": s["parked"], "completion": s["completion_time"],
            "rest": s["rest_time"], "never_arrived": s["never_arrived"], "ended_in": ended,
            "inside": s["flight_pair_violation_samples"] + s["flight_boundary_violation_samples"],
            "min_pair": s["flight_min_pair_distance"] / (2 * r_s),
            "wall": time.perf_counter() - begin}


def _fly(args):
    """:func:`fly`, or the cell with its one-line error (the benchmark goes on)."""
    try:
        return fly(*args)
    except Exception as exc:  # noqa: BLE001 - a cell that raises is a row, not the end
        shape, m, loop, rule = args
        return {"shape": shape, "agents": m, "loop": loop, "rule": rule, "error": str(exc),
                "passed": 0, "parked": 0, "completion": None, "rest": None,
                "never_arrived": {}, "ended_in": {}, "inside": 0, "min_pair": float("nan"),
                "wall": 0.0}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", nargs="+", choices=list(SHAPES), default=list(SHAPES))
    parser.add_argument("--loops", nargs="+", default=list(LOOPS),
                        help="campaign loops by name ('harshest' for the harshest)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--json", type=Path, help="write every flight's figures here")
    args = parser.parse_args(argv)
    loops = [HARSHEST if name == "harshest" else name for name in args.loops]
    for name in loops:
        if name not in LOOPS:
            parser.error(f"--loops: unknown loop {name!r}")
    jobs = [(*cell, rule) for cell in cells(args.shapes, loops) for rule in (True, False)]
    begin = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(_fly, jobs))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    by_cell: dict = {}
    for r in rows:
        by_cell.setdefault((r["shape"], r["agents"], r["loop"]), {})[r["rule"]] = r
    print(f"{'shape':12} {'M':>3} {'loop':44} {'on: arrived':>11} {'done [s]':>9} "
          f"{'off: arrived':>12} {'done [s]':>9} {'on/off':>7} {'inside':>6} {'min pair':>8}")
    worst, jammed = None, []
    for (shape, m, loop), pair in by_cell.items():
        on, off = pair[True], pair[False]
        ratio = (on["completion"] / off["completion"]) if on["completion"] and \
            off["completion"] else None
        for r in (on, off):
            if "error" in r:
                print(f"ERROR: {shape} {m} agents, {loop}, rule {'on' if r['rule'] else 'off'}:"
                      f" {r['error']}")
        if on["passed"] < m:
            jammed.append(on)
        if ratio is not None and (worst is None or ratio > worst[0]):
            worst = (ratio, shape, m, loop)
        print(f"{shape:12} {m:>3} {loop:44} {on['passed']:>5}/{m:<5} "
              f"{on['completion'] or float('nan'):>9.2f} {off['passed']:>6}/{m:<5} "
              f"{off['completion'] or float('nan'):>9.2f} "
              f"{ratio if ratio is not None else float('nan'):>7.3f} "
              f"{on['inside'] + off['inside']:>6} {min(on['min_pair'], off['min_pair']):>8.3f}")
    n = len(by_cell)
    print(f"\n{n} cells, {len(rows)} flights in {time.perf_counter() - begin:.0f} s")
    print(f"every agent arrived with the rule: {n - len(jammed)}/{n} cells; without it: "
          f"{sum(pair[False]['passed'] == pair[False]['agents'] for pair in by_cell.values())}"
          f"/{n}")
    print(f"samples inside, every flight: {sum(r['inside'] for r in rows)}")
    if worst:
        print(f"worst cost of the rule: {worst[0]:.3f} ({worst[1]}, {worst[2]} agents, "
              f"{worst[3]})")
    for r in jammed:
        print(f"JAMMED: {r['shape']} {r['agents']} agents, {r['loop']}: "
              f"{r['passed']}/{r['agents']} arrived; never: {r['never_arrived']}; "
              f"ended in quadrangle {r['ended_in']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
