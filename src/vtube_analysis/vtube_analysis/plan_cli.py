"""``vtube-plan MAP.yaml --start X Y --goal X Y --agents N ...``: plan a connected quadrangle
tube through an occupancy map (``vtube_planning.planner``), write the scenario that
``vtube-batch`` and ``vtube-launch`` run as it is, and draw it (``--png``).

Room: command line and figure; the planning is ``vtube_planning``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import yaml

from vtube_msgs_py.scenario import scenario_from_dict
from vtube_planning.exit_plan import REACH
from vtube_planning.occupancy import MapError, OccupancyMap, read_map
from vtube_planning.planner import Plan, PlanError, plan


def draw(path: Path, occ: OccupancyMap, result: Plan) -> None:
    """The map, the grid path, the tube with its trapezoids, the start grid and the goal."""
    from matplotlib.figure import Figure
    from matplotlib.transforms import Affine2D

    from vtube_analysis.tube_check import draw_tube, save_map_figure

    scenario = scenario_from_dict(result.scenario, "<planned>")
    w, h = occ.extent()
    fig = Figure(figsize=(10, max(3.0, 10 * h / w) + 0.8))
    ax = fig.add_subplot()
    image = ax.imshow(np.where(occ.blocked, 0.25, 1.0), cmap="gray", vmin=0, vmax=1,
                      origin="lower", extent=(0, w, 0, h), interpolation="nearest")
    image.set_transform(Affine2D().rotate(occ.origin[2]).translate(*occ.origin[:2])
                        + ax.transData)
    draw_tube(ax, scenario)
    ax.plot(*result.path.T, color="tab:green", lw=0.8, label="grid path")
    ax.plot(*result.waypoints.T, "o-", color="tab:purple", ms=3, lw=1.0, label="waypoints")
    goal = result.waypoints[-1]
    ax.plot(*goal, "*", color="tab:red", ms=12, label="goal")
    corners = occ.to_world(np.array([[0, 0], [w, 0], [w, h], [0, h]]))
    ax.set_xlim(corners[:, 0].min(), corners[:, 0].max())
    ax.set_ylim(corners[:, 1].min(), corners[:, 1].max())
    save_map_figure(fig, ax, path, f"{Path(occ.source).name}: {scenario.tube.n_quads} "
                    f"quadrangles, {scenario.n_agents} agents, path {result.length:.1f} m")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="vtube-plan", description="Plan a connected quadrangle tube through a map.")
    parser.add_argument("map", type=Path, help="map_server YAML file")
    parser.add_argument("--start", type=float, nargs=2, required=True, metavar=("X", "Y"))
    parser.add_argument("--goal", type=float, nargs=2, required=True, metavar=("X", "Y"))
    parser.add_argument("--agents", type=int, required=True)
    parser.add_argument("--safety-radius", type=float, required=True, help="r_s [m]")
    parser.add_argument("--avoidance-radius", type=float, required=True, help="r_a [m]")
    parser.add_argument("--max-speed", type=float, required=True, help="v_m [m/s]")
    parser.add_argument("--frame-id", default="map", help="the tube's frame (default map)")
    parser.add_argument("--exit-reach", type=float, default=REACH, metavar="M",
                        help="how far before the goal the tube may end, its exit area then "
                             f"holding the goal [m] (default {REACH:g})")
    parser.add_argument("--out", type=Path, help="scenario file to write (default: stdout)")
    parser.add_argument("--png", type=Path, help="figure to write")
    args = parser.parse_args(argv)
    try:
        occ = read_map(args.map)
        if not args.exit_reach >= 0:
            raise PlanError(f"--exit-reach must be >= 0 m, got {args.exit_reach:g}")
        result = plan(occ, args.start, args.goal, args.agents, args.safety_radius,
                      args.avoidance_radius, args.max_speed, args.frame_id, args.exit_reach)
    except (MapError, PlanError) as exc:
        print(f"vtube-plan: error: {exc}", file=sys.stderr)
        return 2
    text = (f"# vtube-plan {args.map} --start {args.start[0]:g} {args.start[1]:g} --goal "
            f"{args.goal[0]:g} {args.goal[1]:g} --agents {args.agents} --safety-radius "
            f"{args.safety_radius:g} --avoidance-radius {args.avoidance_radius:g} "
            f"--max-speed {args.max_speed:g}\n"
            + yaml.safe_dump(result.scenario, sort_keys=False, default_flow_style=None))
    try:
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(text)
        else:
            sys.stdout.write(text)
        if args.png:
            args.png.parent.mkdir(parents=True, exist_ok=True)
            draw(args.png, occ, result)
    except OSError as exc:
        print(f"vtube-plan: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    n_quads = len(result.waypoints) - 1
    print(f"vtube-plan: {n_quads} quadrangles, path {result.length:.2f} m, half-widths "
          f"{result.half_widths.min():.2f}..{result.half_widths.max():.2f} m, planned in "
          f"{result.seconds:.2f} s" + (f" -> {args.out}" if args.out else ""), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
