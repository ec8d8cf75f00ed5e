"""A slow agent ahead of faster ones: how soon are they all past it? (prints, asserts
nothing).

The tube is ``vtube_sim.shapes.crawler``: 7 m wide, ``agent_0`` at 0.2 m/s a little ahead
of eleven at 1.2 m/s, flown by the batch in the harshest campaign loop (agents told it) with
each law asked for. For each: when the last faster agent got past the crawler (its
progress along the tube beyond the crawler's, for good), when the crawler itself arrived,
and samples inside ``2 r_s`` or ``r_s``.

    .venv/bin/python test/bench/bench_crawler.py
    .venv/bin/python test/bench/bench_crawler.py --laws modified vtube orca --loop ideal
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from vtube_analysis.bag import read_trajectories
from vtube_analysis.metrics import past_for_good
from vtube_msgs_py.scenario import scenario_from_dict
from vtube_sim.batch import simulate
from vtube_sim.campaign import HARSHEST, LOOPS, _told
from vtube_sim.shapes import crawler


def fly(law: str, loop_name: str, **shape) -> dict:
    scenario = scenario_from_dict(crawler(**shape), source="crawler")
    scenario = replace(scenario, agent=replace(scenario.agent, **_told(LOOPS[loop_name])))
    with tempfile.TemporaryDirectory() as tmp:
        s = simulate(scenario, Path(tmp) / "run", progress=False, law=law,
                     loop=replace(scenario.sim, **LOOPS[loop_name]), figures=False)
        traj = read_trajectories(Path(tmp) / "run" / "bag")
    past = past_for_good(scenario.tube, traj.times, traj.positions, scenario.names[0])
    never = [n for n, t in past.items() if t is None]
    return {"law": law, "loop": loop_name, "last_past": None if never else max(past.values()),
            "never_past": never, "passed": s["passed"], "completion": s["completion_time"],
            "inside": s["flight_pair_violation_samples"] + s["flight_boundary_violation_samples"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--laws", nargs="+", default=["modified"])
    parser.add_argument("--loop", default="harshest")
    parser.add_argument("--agents", type=int, default=12)
    parser.add_argument("--safety-radius", type=float, default=0.35, help="r_s [m]")
    parser.add_argument("--avoidance-radius", type=float, default=0.6, help="r_a [m]")
    parser.add_argument("--speed", type=float, default=1.2, help="the others' v_m [m/s]")
    parser.add_argument("--across", type=int, default=3, help="the others' rows across")
    args = parser.parse_args(argv)
    loop = HARSHEST if args.loop == "harshest" else args.loop
    if loop not in LOOPS:
        parser.error(f"--loop: unknown loop {args.loop!r}")
    print(f"{'law':9} {'all past the crawler [s]':>24} {'never past':>10} {'passed':>7} "
          f"{'done [s]':>9} {'inside':>6}   ({loop})")
    for law in args.laws:
        r = fly(law, loop, m=args.agents, r_s=args.safety_radius,
                r_a=args.avoidance_radius, max_speed=args.speed, across=args.across)
        last = "-" if r["last_past"] is None else f"{r['last_past']:.1f}"
        print(f"{law:9} {last:>24} {len(r['never_past']):>10} {r['passed']:>4}/{args.agents:<2} "
              f"{r['completion'] or float('nan'):>9.2f} {r['inside']:>6}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
