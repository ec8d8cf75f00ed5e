"""Tube planning on a 600 x 400 cell map (prints figures, asserts nothing).

The map is an office floor 30 m x 20 m at 0.05 m: four rooms off a corridor, doors of
1.2 to 2 m, furniture blocks. For each start/goal pair it prints the planning time of
``vtube_planning.planner.plan`` (map read excluded; median of ``--repeat`` after a warm-up
call, which also compiles the tube's numba kernels, about 1.5 s, once per process), the number of
quadrangles and the narrowest half-width, and then flies the planned scenario in the batch
simulator (ideal loop, dt 5 ms) and prints its passing time (every agent past the finishing
line) against the free-flight lower bound (the farthest agent's distance along the path to
the finishing line at ``v_m``), and the run's minimum distances from the summary.

    .venv/bin/python test/bench/bench_plan.py [--repeat 3] [--out runs/bench_plan]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import numpy as np
import yaml

from vtube_analysis.plan_cli import draw
from vtube_msgs_py.scenario import scenario_from_dict
from vtube_planning.occupancy import read_map, write_map
from vtube_planning.planner import plan
from vtube_sim.batch import simulate

RES = 0.05
AGENTS, R_S, R_A, V_M = 8, 0.2, 0.4, 0.5
ROUTES = {
    "room A to room D": ((3.0, 16.0), (27.0, 4.0)),
    "along the corridor": ((1.5, 10.0), (26.0, 10.0)),
    "to the corridor's end, 1.5 m from the map's edge": ((1.5, 10.0), (28.5, 10.0)),
    "room B to room C": ((12.0, 16.5), (12.0, 3.0)),
}


def office() -> np.ndarray:
    """``(400, 600)`` blocked cells, top row first (the image)."""
    h, w = 400, 600
    b = np.zeros((h, w), bool)

    def box(x0, x1, y0, y1, value=True):
        b[h - int(round(y1 / RES)):h - int(round(y0 / RES)),
          int(round(x0 / RES)):int(round(x1 / RES))] = value

    box(0, 30, 0, 0.2), box(0, 30, 19.8, 20), box(0, 0.2, 0, 20), box(29.8, 30, 0, 20)
    box(0, 30, 12.0, 12.3), box(0, 30, 7.7, 8.0)           # corridor walls, y 8..12
    box(15.0, 15.3, 12.0, 20), box(15.0, 15.3, 0, 8.0)     # rooms A|B above, C|D below
    box(0, 1.0, 8.0, 12.0, False), box(29.0, 30, 8.0, 12.0, False)
    box(0.2, 1.0, 8.0, 12.0, False)
    for x0, width, y0, y1 in ((4.0, 2.0, 12.0, 12.3), (11.0, 1.6, 12.0, 12.3),
                              (11.2, 1.4, 7.7, 8.0), (24.0, 1.2, 7.7, 8.0)):
        box(x0, x0 + width, y0, y1, False)                 # doors
    box(6.5, 9.0, 14.5, 17.5), box(20.0, 23.0, 15.0, 16.0), box(3.0, 6.0, 2.0, 4.5)
    box(18.0, 19.0, 2.0, 6.0), box(16.0, 17.0, 9.3, 10.7)  # furniture, a pillar
    return b


def lower_bound(scenario, waypoints: np.ndarray) -> float:
    """Farthest agent's path distance to the finishing line at v_m [s] (the line may lie
    before the goal, the path's end)."""
    d1 = waypoints[1] - waypoints[0]
    d1 /= np.linalg.norm(d1)
    length = float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum())
    short = float(scenario.tube.forward_normals[-1] @ (waypoints[-1] - scenario.tube.left[-1]))
    ahead = (scenario.positions - waypoints[0]) @ d1
    return (length - short - float(ahead.min())) / V_M


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, help="also write each scenario and figure here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        occ = read_map(write_map(Path(tmp) / "office.yaml", office(), RES))
        print(f"map {occ.shape[1]} x {occ.shape[0]} cells at {RES} m; {AGENTS} agents, r_s "
              f"{R_S} m, r_a {R_A} m, v_m {V_M} m/s")
        print("| route | planning time | quadrangles | narrowest half-width | path | passing "
              "time | free-flight bound | ratio | min pair / 2 r_s | min boundary / r_s |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        plan(occ, *ROUTES["along the corridor"], AGENTS, R_S, R_A, V_M)  # warm-up
        for name, (start, goal) in ROUTES.items():
            times, result = [], None
            for _ in range(args.repeat):
                result = plan(occ, start, goal, AGENTS, R_S, R_A, V_M)
                times.append(result.seconds)
            scenario = scenario_from_dict(result.scenario, name)
            run = Path(tmp) / name.replace(" ", "_")
            summary = simulate(scenario, run, dt=0.005, progress=False)
            bound = lower_bound(scenario, result.waypoints)
            done = summary["completion_time"]
            print(f"| {name} | {statistics.median(times):.2f} s | "
                  f"{len(result.waypoints) - 1} | {result.half_widths.min():.2f} m | "
                  f"{result.length:.1f} m | {done:.1f} s | {bound:.1f} s | "
                  f"{done / bound:.2f} | {summary['min_pair_distance'] / (2 * R_S):.3f} | "
                  f"{summary['min_boundary_distance'] / R_S:.3f} |", flush=True)
            if args.out:
                args.out.mkdir(parents=True, exist_ok=True)
                stem = args.out / name.replace(" ", "_")
                stem.with_suffix(".yaml").write_text(yaml.safe_dump(result.scenario))
                draw(stem.with_suffix(".png"), occ, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
