"""The whole flight on planned maps (prints figures, asserts nothing).

Plans the rooms-and-doors and the slalom maps of ``test/test_plan.py`` (6 agents, r_s 0.2 m,
r_a 0.4 m, 0.5 m/s; the planner adds the exit area), the office floor of ``bench_plan.py``
(8 agents, room A to room D), and the corridor closed 2 m past the goal and the depot floor
with an object 1 m beside it of ``test_plan.py`` (8 agents, r_s 0.3 m, r_a 0.6 m, 1 m/s),
flies each plan in the batch simulator in
the ideal loop and in the campaign's harshest loop (dt 5 ms), and prints, over the whole
flight (from the first pose to the last, after arrival too): min pair distance / 2 r_s,
min clearance to the map's occupied and unknown cells / r_s (the planner's conservative
clearance), how many parked, and the time from go until every agent is at rest against
the ideal run's completion (every agent past the finishing line).

    .venv/bin/python test/bench/bench_flight.py
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from bench_plan import office  # noqa: E402
from test_plan import RES, corridor, depot, rooms, slalom  # noqa: E402

from vtube_analysis.report import write_report  # noqa: E402
from vtube_msgs_py.scenario import scenario_from_dict  # noqa: E402
from vtube_planning.occupancy import read_map, write_map  # noqa: E402
from vtube_planning.planner import plan  # noqa: E402
from vtube_sim.batch import simulate  # noqa: E402
from vtube_sim.campaign import HARSHEST, LOOPS, _told  # noqa: E402

SMALL, BIG = (0.2, 0.4, 0.5), (0.3, 0.6, 1.0)  # r_s, r_a [m], v_m [m/s]
MAPS = {
    "rooms": (rooms, (1.5, 5.0), (18.0, 5.0), 6, SMALL),
    "slalom": (slalom, (1.5, 6.0), (21.0, 3.0), 6, SMALL),
    "office, room A to room D": (office, (3.0, 16.0), (27.0, 4.0), 8, SMALL),
    "corridor, 2 m before its end wall": (corridor, (2.0, 6.2), (37.8, 6.2), 8, BIG),
    "depot, 1 m beside an object": (depot, (2.0, 7.5), (24.5, 7.0), 8, BIG),
}


def main() -> int:
    print("| map | loop | min pair / 2 r_s | min map clearance / r_s | parked | at rest "
          "[s from go] | ideal completion [s] | at rest / ideal completion |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name, (image, start, goal, agents, radii) in MAPS.items():
            occ = read_map(write_map(Path(tmp) / f"{name[:6]}.yaml", image(), RES))
            scenario = scenario_from_dict(plan(occ, start, goal, agents, *radii).scenario,
                                          name)
            ideal_completion = None
            for loop_name in ("ideal", HARSHEST):
                loop = LOOPS[loop_name]
                flown = replace(scenario, agent=replace(scenario.agent, **_told(loop)))
                out = Path(tmp) / f"{name[:6]}_{len(loop)}"
                simulate(flown, out, progress=False,
                         loop=replace(flown.sim, dt=0.005, **loop))
                s = write_report(out / "bag", out, flown, occupancy=occ)
                if loop_name == "ideal":
                    ideal_completion = s["completion_time"]
                r_s = flown.safety_radius
                rest = s["rest_time"]
                ratio = "-" if rest is None else f"{rest / ideal_completion:.2f}"
                print(f"| {name} | {loop_name} | {s['flight_min_pair_distance'] / (2 * r_s):.3f}"
                      f" | {s['min_map_clearance'] / r_s:.3f} | {s['parked']}/{flown.n_agents}"
                      f" | {'-' if rest is None else f'{rest:.1f}'} | {ideal_completion:.1f} | "
                      f"{ratio} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
