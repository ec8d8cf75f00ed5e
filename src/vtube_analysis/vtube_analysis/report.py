"""Summary and figures of a run, computed from its rosbag2 alone (``vtube-report``).

Room: analysis (no ROS needed). The batch simulator and the launcher call
:func:`write_report` on the bag they recorded, so a simulated run, a live ROS run and a real
flight recorded with ``ros2 bag record`` are judged by the same code
(:mod:`vtube_analysis.metrics`), on the ground truth where the bag has it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from vtube_analysis.bag import BagError, Trajectories, read_trajectories
from vtube_analysis.metrics import (
    DEFAULT_RATE,
    RunMetrics,
    compute_metrics,
    map_clearance,
    summarize,
)
from vtube_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from vtube_planning.occupancy import MapError, read_map


def plot_snapshots(path, traj: Trajectories, metrics: RunMetrics,
                   safety_radius: float | None = None, max_speeds: dict | None = None,
                   count: int = 4) -> None:
    """The paper's snapshot figure over the whole flight: the tube, its exit area and slots,
    and the agents at ``count`` instants from the first pose to the last, coloured by max
    speed, safety discs drawn; every pose of the flight inside the axes."""
    from matplotlib import colormaps
    from matplotlib.collections import PatchCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon

    tube = traj.tube
    exit_area = metrics.exit_area
    instants = np.linspace(0.0, metrics.grid[-1], count)
    if max_speeds:
        values = np.array([max_speeds.get(n, np.nan) for n in metrics.names])
        label = "max speed [m/s]"
    else:
        values = np.arange(len(metrics.names), dtype=float)
        label = "agent"
    low, high = np.nanmin(values), np.nanmax(values)
    norm = Normalize(low, high) if high > low else Normalize(low - 1.0, low + 1.0)
    cmap = colormaps["viridis"]
    outline = tube.outline()
    seen = metrics.positions[~np.isnan(metrics.positions[..., 0])]
    shapes = [outline, seen] + ([exit_area.polygon] if exit_area is not None else [])
    points = np.vstack(shapes)
    radius = safety_radius if safety_radius else 0.02 * max(np.ptp(outline, axis=0))
    pad = 1.5 * radius
    lo, hi = points.min(axis=0) - pad, points.max(axis=0) + pad
    span = hi - lo
    fig = Figure(figsize=(10, count * (8.0 * span[1] / max(span[0], 1e-9) + 0.7)),
                 layout="constrained")
    axes = fig.subplots(count, 1, squeeze=False)[:, 0]
    for ax, t in zip(axes, instants, strict=True):
        k = int(np.clip(np.searchsorted(metrics.grid, t), 0, metrics.grid.size - 1))
        ax.add_patch(Polygon(outline, closed=True, facecolor="0.93", edgecolor="0.2"))
        for left, right in zip(tube.left, tube.right, strict=True):
            ax.plot(*np.stack([left, right]).T, color="0.6", lw=0.6)
        if exit_area is not None:
            ax.add_patch(Polygon(exit_area.polygon, closed=True, facecolor="0.97",
                                 edgecolor="0.45", ls="--", lw=0.8))
            ax.plot(*exit_area.slots.T, "+", color="0.55", ms=4, mew=0.8)
        shown = ~np.isnan(metrics.positions[k, :, 0])
        p = metrics.positions[k, shown]
        discs = PatchCollection([Circle(xy, radius) for xy in p], cmap=cmap, norm=norm,
                                edgecolor="tab:red", linewidth=0.8)
        discs.set_array(values[shown])
        ax.add_collection(discs)
        ax.set_title(f"t = {metrics.grid[k]:.1f} s", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_ylabel("y [m]")
    axes[-1].set_xlabel("x [m]")
    if high > low:
        fig.colorbar(discs, ax=list(axes), label=label, shrink=0.8)
    elif max_speeds:
        fig.suptitle(f"every agent's max speed {low:g} m/s", fontsize=9)
    fig.savefig(path, dpi=110)


def plot_distances(path, metrics: RunMetrics, safety_radius: float | None = None) -> None:
    """The paper's second figure: minimum inter-agent distance (with 2 r_s) and minimum
    boundary distance (with r_s) over time."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5.5))
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.plot(metrics.grid, metrics.min_pair, color="tab:blue", label="min distance between agents")
    bottom.plot(metrics.grid, metrics.min_boundary, color="tab:green",
                label="min distance to tube boundary")
    if safety_radius:
        top.axhline(2 * safety_radius, color="tab:red", ls="--", label="2 r_s")
        bottom.axhline(safety_radius, color="tab:red", ls="--", label="r_s")
    top.set_ylabel("distance [m]")
    bottom.set_ylabel("distance [m]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def write_report(bag: Path, out: Path, scenario: Scenario | None = None,
                 compute_time_per_step: float | None = None, extra: dict | None = None,
                 rate: float = DEFAULT_RATE, occupancy=None, figures: bool = True,
                 dead: dict | None = None) -> dict:
    """Read ``bag``, write ``out/summary.json`` and (``figures``) ``out/snapshots.png`` and
    ``out/distances.png`` (``occupancy``: a map to measure every agent's clearance against,
    the whole flight; ``dead``: the agents the run knows dead, ``{name: what it knows}``).

    Returns:
        The summary.
    """
    traj = read_trajectories(bag)
    exit_area = traj.exit_area if traj.exit_area is not None else (
        scenario.exit_area if scenario else None)
    metrics = compute_metrics(traj.tube, traj.names, traj.times, traj.positions, rate,
                              exit_area)
    r_s = scenario.safety_radius if scenario else None
    speeds = ({n: float(v) for n, v in zip(scenario.names, scenario.max_speeds, strict=True)}
              if scenario else None)
    summary = summarize(metrics, r_s, compute_time_per_step,
                        {"judged_on": traj.source, "go_time": traj.go,
                         "recovered": traj.recovered, **(extra or {})},
                        origin=traj.go or 0.0, dead=dead)
    if occupancy is not None:
        summary["min_map_clearance"] = map_clearance(occupancy, metrics)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if figures:
        plot_snapshots(out / "snapshots.png", traj, metrics, r_s, speeds)
        plot_distances(out / "distances.png", metrics, r_s)
    return summary


def main(argv=None) -> int:
    """``vtube-report BAG --out DIR [--scenario FILE]``."""
    parser = argparse.ArgumentParser(
        prog="vtube-report",
        description="Summary and figures of a run from any rosbag2 holding /vtube/tube and "
                    "/<name>/pose topics.")
    parser.add_argument("bag", type=Path, help="rosbag2 directory (sqlite3 or MCAP)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--scenario", type=Path, help="scenario file for r_s and max speeds")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE,
                        help=f"metrics grid rate [Hz] (default {DEFAULT_RATE:g})")
    parser.add_argument("--map", type=Path, help="map_server map YAML: also measure every "
                        "agent's clearance to occupied and unknown cells, the whole flight")
    args = parser.parse_args(argv)
    try:
        if not args.rate > 0:
            raise ValueError(f"--rate: must be > 0, got {args.rate}")
        scenario = load_scenario(args.scenario) if args.scenario else None
        occupancy = read_map(args.map) if args.map else None
        summary = write_report(args.bag, args.out, scenario, rate=args.rate,
                               occupancy=occupancy)
    except (BagError, ScenarioError, MapError, ValueError) as exc:
        print(f"vtube-report: error: {exc}", file=sys.stderr)
        return 2
    if summary["recovered"]:
        print(f"vtube-report: {summary['recovered']} (vtube-bag recover writes a complete "
              f"copy)", file=sys.stderr)
    print(summary_line(summary, args.out))
    return 0


def summary_line(summary: dict, out: Path) -> str:
    def fmt(x):
        return "n/a" if x is None else f"{x:.3f}"
    line = (f"{summary['passed']}/{summary['agents']} passed, completion "
            f"{fmt(summary['completion_time'])} s, min pair {fmt(summary['min_pair_distance'])} m,"
            f" min boundary {fmt(summary['min_boundary_distance'])} m; whole flight: min pair "
            f"{fmt(summary['flight_min_pair_distance'])} m, min boundary "
            f"{fmt(summary['flight_min_boundary_distance'])} m")
    if summary.get("exit_area"):
        line += f", {summary.get('parked')} parked, at rest at {fmt(summary['rest_time'])} s"
    if "min_map_clearance" in summary:
        line += f", map clearance {fmt(summary['min_map_clearance'])} m"
    return f"{line} -> {out}"


if __name__ == "__main__":
    sys.exit(main())
