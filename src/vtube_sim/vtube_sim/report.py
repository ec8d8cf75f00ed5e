"""Metrics, summary and figures of a run, computed from its rosbag2 alone (``vtube-report``).

Room: analysis. The batch simulator and the launcher call :func:`write_report` on the bag
they recorded, so a simulated run, a live ROS run and a real flight recorded with
``ros2 bag record`` are judged by the same code.

Metrics are taken on a common time grid (zero-order hold of each agent's latest pose):

* an agent has *passed* from the first grid time its position is past the finishing line;
* ``min_pair_distance``: smallest distance between two agents that have not passed;
* ``min_boundary_distance``: smallest signed distance of an agent that has not passed to
  the tube's legs (negative outside).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from vtube_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from vtube_sim.bag import BagError, Trajectories, read_trajectories

#: Grid rate of the metrics [Hz].
DEFAULT_RATE = 100.0


@dataclass
class RunMetrics:
    """Metrics of a run.

    Attributes:
        names: Agent names ``(M,)``.
        grid: Grid times ``(T,)`` [s].
        positions: ``(T, M, 2)`` [m] (NaN before an agent's first pose).
        in_tube: ``(T, M)`` agent has a pose and has not passed.
        pass_times: ``(M,)`` [s], NaN for an agent that never passed.
        min_pair: ``(T,)`` smallest pair distance among agents in the tube [m] (NaN if < 2).
        min_boundary: ``(T,)`` smallest boundary distance among agents in the tube [m].
    """

    names: list
    grid: np.ndarray
    positions: np.ndarray
    in_tube: np.ndarray
    pass_times: np.ndarray
    min_pair: np.ndarray
    min_boundary: np.ndarray


def compute_metrics(traj: Trajectories, rate: float = DEFAULT_RATE) -> RunMetrics:
    """Resample the trajectories on a grid at ``rate`` [Hz] and compute the metrics."""
    tube, names = traj.tube, traj.names
    end = max(traj.times[n][-1] for n in names)
    grid = np.arange(0.0, end + 0.5 / rate, 1.0 / rate)
    m = len(names)
    pos = np.full((grid.size, m, 2), np.nan)
    for a, n in enumerate(names):
        idx = np.searchsorted(traj.times[n], grid + 1e-9, side="right") - 1
        ok = idx >= 0
        pos[ok, a] = traj.positions[n][idx[ok]]
    valid = ~np.isnan(pos[..., 0])
    flat = np.where(valid[..., None], pos, 0.0).reshape(-1, 2)
    passed_now = (tube.locate(flat) > tube.n_quads).reshape(grid.size, m) & valid
    ever = np.logical_or.accumulate(passed_now, axis=0)
    first = np.where(ever.any(axis=0), ever.argmax(axis=0), -1)
    pass_times = np.where(first >= 0, grid[np.maximum(first, 0)], np.nan)
    in_tube = valid & ~ever
    boundary = tube.boundary_distance(flat).reshape(grid.size, m)
    min_boundary = np.where(in_tube, boundary, np.inf).min(axis=1)
    min_boundary[~in_tube.any(axis=1)] = np.nan
    min_pair = np.full(grid.size, np.nan)
    for k in range(grid.size):
        active = pos[k, in_tube[k]]
        if len(active) >= 2:
            dist, _ = cKDTree(active).query(active, k=2)
            min_pair[k] = dist[:, 1].min()
    return RunMetrics(names=names, grid=grid, positions=pos, in_tube=in_tube,
                      pass_times=pass_times, min_pair=min_pair, min_boundary=min_boundary)


def _nanmin(values: np.ndarray):
    finite = values[np.isfinite(values)]
    return float(finite.min()) if finite.size else None


def summarize(metrics: RunMetrics, safety_radius: float | None = None,
              compute_time_per_step: float | None = None, extra: dict | None = None) -> dict:
    """The ``summary.json`` content."""
    passed = ~np.isnan(metrics.pass_times)
    all_passed = bool(passed.all())
    summary = {
        "agents": len(metrics.names),
        "names": list(metrics.names),
        "passed": int(passed.sum()),
        "all_passed": all_passed,
        "completion_time": float(np.nanmax(metrics.pass_times)) if all_passed else None,
        "pass_times": {n: (None if np.isnan(t) else float(t))
                       for n, t in zip(metrics.names, metrics.pass_times, strict=True)},
        "min_pair_distance": _nanmin(metrics.min_pair),
        "min_boundary_distance": _nanmin(metrics.min_boundary),
        "safety_radius": safety_radius,
        "compute_time_per_step": compute_time_per_step,
        "duration": float(metrics.grid[-1]) if metrics.grid.size else 0.0,
    }
    if safety_radius is not None:
        summary["pair_violation_samples"] = int(
            (metrics.min_pair[np.isfinite(metrics.min_pair)] <= 2 * safety_radius).sum())
        summary["boundary_violation_samples"] = int(
            (metrics.min_boundary[np.isfinite(metrics.min_boundary)] <= safety_radius).sum())
    summary.update(extra or {})
    return summary


def plot_snapshots(path, traj: Trajectories, metrics: RunMetrics,
                   safety_radius: float | None = None, max_speeds: dict | None = None,
                   count: int = 4) -> None:
    """The paper's snapshot figure: tube and agents at ``count`` instants, coloured by max
    speed, safety discs drawn."""
    from matplotlib import colormaps
    from matplotlib.collections import PatchCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon

    tube = traj.tube
    end = np.nanmax(metrics.pass_times) if np.isfinite(metrics.pass_times).any() else None
    last = metrics.grid[-1] if end is None else min(end, metrics.grid[-1])
    instants = np.linspace(0.0, last, count)
    if max_speeds:
        values = np.array([max_speeds.get(n, np.nan) for n in metrics.names])
        label = "max speed [m/s]"
    else:
        values = np.arange(len(metrics.names), dtype=float)
        label = "agent"
    norm = Normalize(np.nanmin(values), max(np.nanmax(values), np.nanmin(values) + 1e-9))
    cmap = colormaps["viridis"]
    outline = tube.outline()
    span = np.ptp(outline, axis=0)
    fig = Figure(figsize=(10, count * (8.0 * span[1] / max(span[0], 1e-9) + 0.7)))
    axes = fig.subplots(count, 1, squeeze=False)[:, 0]
    radius = safety_radius if safety_radius else 0.02 * max(span)
    for ax, t in zip(axes, instants, strict=True):
        k = int(np.clip(np.searchsorted(metrics.grid, t), 0, metrics.grid.size - 1))
        ax.add_patch(Polygon(outline, closed=True, facecolor="0.93", edgecolor="0.2"))
        for left, right in zip(tube.left, tube.right, strict=True):
            ax.plot(*np.stack([left, right]).T, color="0.6", lw=0.6)
        shown = ~np.isnan(metrics.positions[k, :, 0])
        p = metrics.positions[k, shown]
        discs = PatchCollection([Circle(xy, radius) for xy in p], cmap=cmap, norm=norm,
                                edgecolor="tab:red", linewidth=0.8)
        discs.set_array(values[shown])
        ax.add_collection(discs)
        ax.set_title(f"t = {metrics.grid[k]:.1f} s", fontsize=9)
        ax.set_aspect("equal")
        pad = 1.5 * radius
        ax.set_xlim(outline[:, 0].min() - pad, outline[:, 0].max() + pad)
        ax.set_ylim(outline[:, 1].min() - pad, outline[:, 1].max() + pad)
        ax.set_ylabel("y [m]")
    axes[-1].set_xlabel("x [m]")
    fig.colorbar(discs, ax=list(axes), label=label, shrink=0.8)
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
                 rate: float = DEFAULT_RATE) -> dict:
    """Read ``bag``, write ``out/summary.json``, ``out/snapshots.png``, ``out/distances.png``.

    Returns:
        The summary.
    """
    traj = read_trajectories(bag)
    metrics = compute_metrics(traj, rate)
    r_s = scenario.safety_radius if scenario else None
    speeds = ({n: float(v) for n, v in zip(scenario.names, scenario.max_speeds, strict=True)}
              if scenario else None)
    summary = summarize(metrics, r_s, compute_time_per_step, extra)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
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
    args = parser.parse_args(argv)
    try:
        if not args.rate > 0:
            raise ValueError(f"--rate: must be > 0, got {args.rate}")
        scenario = load_scenario(args.scenario) if args.scenario else None
        summary = write_report(args.bag, args.out, scenario, rate=args.rate)
    except (BagError, ScenarioError, ValueError) as exc:
        print(f"vtube-report: error: {exc}", file=sys.stderr)
        return 2
    print(summary_line(summary, args.out))
    return 0


def summary_line(summary: dict, out: Path) -> str:
    def fmt(x):
        return "n/a" if x is None else f"{x:.3f}"
    return (f"{summary['passed']}/{summary['agents']} passed, completion "
            f"{fmt(summary['completion_time'])} s, min pair {fmt(summary['min_pair_distance'])} m,"
            f" min boundary {fmt(summary['min_boundary_distance'])} m -> {out}")


if __name__ == "__main__":
    sys.exit(main())
