"""``vtube-tube SCENARIO --out DIR``: check a scenario's tube for its agents' radii.

Room: analysis (no ROS needed). Prints each quadrangle's revised safety radius and its
margin against Theorem 2 (iii) (the same figures ``Tube.check_clearance`` judges), writes
the tube's vertex form to ``DIR/tube.yaml`` (from a tube given by sections too) and draws
``DIR/tube.png``: the quadrangles, the inscribed and bottom trapezoids of the switching
logic, the start positions with their safety discs, and the exit area with its numbered
parking slots (in fill order). It also says in one line what agents do after the
finishing line. Errors are the scenario loader's
one-line errors, exit code 2; a tube that fails the check exits 1 after printing why.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import yaml

from vtube_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from vtube_msgs_py.tube import TubeError


def clearance_lines(scenario: Scenario) -> list[str]:
    """The table ``vtube-tube`` prints."""
    rows = scenario.tube.clearance(scenario.safety_radius)
    lines = [f"tube of {scenario.source}: {scenario.tube.n_quads} quadrangles, r_s = "
             f"{scenario.safety_radius:g} m, r_a = {scenario.avoidance_radius:g} m",
             f"{'Q':>3} {'r_s prime':>10} {'needed':>8} {'r_t':>8} {'margin':>8} "
             f"{'bottom r_t':>11} {'its margin':>11}"]
    for c in rows:
        bottom = "-" if c.bottom_half_width is None else f"{c.bottom_half_width:.3f}"
        its = "-" if c.bottom_margin is None or c.bottom_half_width is None else \
            f"{c.bottom_half_width - c.bottom_margin:.3f}"
        lines.append(f"{c.quadrangle:>3} {c.revised_radius:>10.3f} {c.needed:>8.3f} "
                     f"{c.half_width:>8.3f} {c.margin:>8.3f} {bottom:>11} {its:>11}")
    return lines


def vertex_form(scenario: Scenario) -> dict:
    """The tube as ``{tube: {frame_id, left, right}}`` (what the tube server reads)."""
    tube = scenario.tube
    return {"tube": {"frame_id": tube.frame_id,
                     "left": [[round(float(x), 9) for x in p] for p in tube.left],
                     "right": [[round(float(x), 9) for x in p] for p in tube.right]}}


def plot_tube(path: Path, scenario: Scenario) -> None:
    """Quadrangles, inscribed (blue) and bottom (orange) trapezoids, safety discs."""
    from matplotlib.figure import Figure

    area = scenario.exit_area
    points = np.vstack([scenario.tube.outline(), scenario.positions,
                        *([area.polygon] if area is not None else [])])
    pad = 2 * scenario.safety_radius
    lo, hi = points.min(axis=0) - pad, points.max(axis=0) + pad
    span = hi - lo
    fig = Figure(figsize=(12, max(3.0, 10 * span[1] / max(span[0], 1e-9)) + 0.8))
    ax = fig.add_subplot()
    draw_tube(ax, scenario)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    save_map_figure(fig, ax, path, f"{Path(scenario.source).name}: {scenario.tube.n_quads} "
                    f"quadrangles, {scenario.n_agents} agents (r_s = "
                    f"{scenario.safety_radius:g} m)")


def save_map_figure(fig, ax, path: Path, title: str) -> None:
    """Equal axes in metres, the title, the legend beside the axes (never over the
    airspace), then the PNG."""
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def draw_tube(ax, scenario: Scenario) -> None:
    """Draw the tube, its trapezoids and the start discs on a matplotlib axis."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle, Polygon

    tube = scenario.tube
    outline = tube.outline()
    ax.add_patch(Polygon(outline, closed=True, facecolor="0.95", edgecolor="0.1", lw=1.5,
                         alpha=0.8))
    for q in range(1, tube.n_quads + 1):
        ins = tube.inscribed_trapezoid(q)
        ax.add_patch(Polygon([ins.sl, ins.sr, ins.fr, ins.fl], closed=True, facecolor="tab:blue",
                             alpha=0.15, edgecolor="tab:blue", lw=0.8,
                             label="inscribed trapezoids" if q == 1 else None))
        bottom = tube.bottom_trapezoid(q)
        if bottom is not None:
            ax.add_patch(Polygon([bottom.sl, bottom.sr, bottom.fr, bottom.fl], closed=True,
                                 facecolor="tab:orange", alpha=0.35, edgecolor="tab:orange",
                                 lw=0.8, label="bottom trapezoids"
                                 if not any(t.get_label() == "bottom trapezoids"
                                            for t in ax.patches) else None))
        centre = tube.quadrangle(q).mean(axis=0)
        ax.text(*centre, f"Q{q}", ha="center", va="center", fontsize=9, color="0.3")
    for left, right in zip(tube.left, tube.right, strict=True):
        ax.plot(*np.stack([left, right]).T, color="0.5", lw=0.8)
    ax.add_collection(PatchCollection(
        [Circle(p, scenario.safety_radius) for p in scenario.positions], facecolor="tab:red",
        alpha=0.35, edgecolor="tab:red"))
    area = scenario.exit_area
    if area is not None:
        ax.add_patch(Polygon(area.polygon, closed=True, facecolor="tab:green", alpha=0.12,
                             edgecolor="tab:green", lw=1.2, label="exit area"))
        ax.add_collection(PatchCollection(
            [Circle(p, scenario.safety_radius) for p in area.slots], facecolor="none",
            edgecolor="tab:green", lw=0.8, label=f"{len(area.slots)} parking slots"))
        for k, p in enumerate(area.slots[:min(len(area.slots), 99)]):
            ax.text(*p, str(k), ha="center", va="center", fontsize=6, color="tab:green")


def arrival_line(scenario: Scenario) -> str:
    """One line: what agents do after the finishing line."""
    if scenario.on_arrival == "fly_on":
        if scenario.exit_area is None and np.isinf(scenario.agent.exit_distance):
            return ("after the finishing line: nothing stops the agents (no exit area: they "
                    "fly on along t_c,N; add an exit section to park them)")
        return f"after the finishing line: {scenario.on_arrival} (agents.on_arrival)"
    area = scenario.exit_area
    if area is None:
        return f"after the finishing line: {scenario.on_arrival}, but no exit area"
    return (f"after the finishing line: {scenario.on_arrival} in the exit area, "
            f"{len(area.slots)} slots for {scenario.n_agents} agents, filled farthest from the "
            f"line first")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-tube", description=__doc__.split("\n")[0])
    parser.add_argument("scenario", type=Path, help="scenario YAML file")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"vtube-tube: error: {exc}", file=sys.stderr)
        return 2
    for line in clearance_lines(scenario):
        print(line)
    print(arrival_line(scenario))
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "tube.yaml").write_text(yaml.safe_dump(vertex_form(scenario),
                                                           sort_keys=False))
        plot_tube(args.out / "tube.png", scenario)
    except OSError as exc:
        print(f"vtube-tube: error: {args.out}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"wrote {args.out / 'tube.yaml'} and {args.out / 'tube.png'}")
    try:
        scenario.tube.check_clearance(scenario.safety_radius, scenario.avoidance_radius)
    except TubeError as exc:
        print(f"vtube-tube: the tube does not suit these agents: {exc}", file=sys.stderr)
        return 1
    print("the tube suits these agents (Theorem 2 (iii) and the revised radii hold)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
