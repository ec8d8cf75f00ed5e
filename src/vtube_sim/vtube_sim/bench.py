"""``vtube-bench``: the paper's controller, vtube's own law, CBF-QP and ORCA on the same
scenarios, in one process, in the ideal loop and (``--loops``) the harshest campaign loop;
and the paper's controller at scale.

Room: benchmark. Prints a table and writes ``OUT/bench.json`` and ``OUT/bench.png``.
Every run goes through the batch simulator (same integrator, bag and report), so every
controller is judged by the same metrics, computed from its bag:

* compute time per agent-step (median, p95) and its ratio to the paper's controller;
* completion time; passing efficiency: per agent, its free-flight time along the tube's
  centreline (from its start, at its max speed) over its actual passing time (mean, worst);
* minimum inter-agent and boundary distances, violation samples, agents that never passed.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np

from vtube_agent.laws import available_laws, make_law
from vtube_analysis.bag import read_trajectories
from vtube_analysis.metrics import passing_efficiency
from vtube_msgs_py.scenario import ScenarioError, load_scenario
from vtube_msgs_py.tube import Tube
from vtube_sim.batch import simulate

SCENARIOS = ("paper_sim", "paper_lab", "zigzag", "neck", "sharp_turn")
CONTROLLERS = ("modified", "vtube", "cbf", "orca")
#: The loops ``--loops`` may name: the scenario's own (ideal) and the campaign's harshest.
BENCH_LOOPS = ("ideal", "harshest")

SCALE_SIZES = (20, 100, 500, 2000)


def run_one(scenario_path: Path, controller: str, out: Path, dt: float | None,
            loop: str = "ideal") -> dict:
    """One batch run and its benchmark metrics, in the ``ideal`` loop (the scenario's) or
    the ``harshest`` campaign loop (agents told its bounds)."""
    from vtube_sim.campaign import HARSHEST, LOOPS, _told

    scenario = load_scenario(scenario_path)
    sim = None
    if loop == "harshest":
        scenario = replace(scenario, agent=replace(scenario.agent, **_told(LOOPS[HARSHEST])))
        sim = replace(scenario.sim, **LOOPS[HARSHEST])
    begin = time.perf_counter()
    summary = simulate(scenario, out, dt=dt, law=controller, progress=False, loop=sim)
    wall = time.perf_counter() - begin
    traj = read_trajectories(out / "bag")
    starts = np.array([traj.positions[n][0] for n in scenario.names])
    pass_times = np.array([np.nan if summary["pass_times"][n] is None
                           else summary["pass_times"][n] for n in scenario.names])
    eff = passing_efficiency(scenario.tube, starts, scenario.max_speeds, pass_times)
    return {
        "scenario": scenario_path.stem, "controller": controller, "loop": loop,
        "agents": scenario.n_agents,
        "dt": summary["dt"], "wall_time": wall,
        "compute_per_agent_step_median": summary["compute_time_per_agent_step_median"],
        "compute_per_agent_step_p95": summary["compute_time_per_agent_step_p95"],
        "completion_time": summary["completion_time"],
        "efficiency_mean": float(np.nanmean(eff)) if np.isfinite(eff).any() else None,
        "efficiency_worst": float(np.nanmin(eff)) if np.isfinite(eff).any() else None,
        "min_pair_distance": summary["min_pair_distance"],
        "min_boundary_distance": summary["min_boundary_distance"],
        "pair_violation_samples": summary["pair_violation_samples"],
        "boundary_violation_samples": summary["boundary_violation_samples"],
        "never_passed": summary["agents"] - summary["passed"],
        "infeasible_qp_steps": summary.get("infeasible_qp_steps"),
    }


def scaling(sizes=SCALE_SIZES, steps: int = 50) -> list[dict]:
    """The paper's controller on a jittered grid in a long 40 m wide tube: time per step
    and peak memory allocated per step."""
    rows = []
    for m in sizes:
        tube, pos, vm = wide_swarm(m)
        law = make_law("modified", tube, 0.5, 0.8)
        law.commands(pos, vm)
        begin = time.perf_counter()
        for _ in range(steps):
            law.commands(pos, vm)
        per_step = (time.perf_counter() - begin) / steps
        tracemalloc.start()
        law.commands(pos, vm)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rows.append({"agents": m, "time_per_step": per_step, "peak_memory_bytes": peak})
    return rows


def wide_swarm(m: int, spacing: float = 1.1, seed: int = 0):
    """A tube 40 m wide and long enough for m agents on a jittered grid (30 rows)."""
    rows = 30
    cols = int(np.ceil(m / rows))
    length = cols * spacing + 20.0
    tube = Tube([[0, 20], [length / 2, 21], [length, 20]],
                [[0, -20], [length / 2, -21], [length, -20]])
    gx, gy = np.meshgrid(5.0 + spacing * np.arange(cols), spacing * (np.arange(rows) - rows / 2))
    rng = np.random.default_rng(seed)
    pos = np.column_stack([gx.ravel(), gy.ravel()])[:m] + rng.uniform(-0.02, 0.02, (m, 2))
    return tube, pos, rng.uniform(0.5, 3.0, m)


def growth_exponent(rows: list[dict]) -> float:
    """Slope of log(time per step) against log(M)."""
    m = np.log([r["agents"] for r in rows])
    t = np.log([r["time_per_step"] for r in rows])
    return float(np.polyfit(m, t, 1)[0])


def _fmt(x, unit="", scale=1.0, digits=3):
    return "-" if x is None else f"{x * scale:.{digits}g}{unit}"


def print_table(rows: list[dict]) -> None:
    base = {(r["scenario"], r["loop"]): r["compute_per_agent_step_median"] for r in rows
            if r["controller"] == "modified"}
    print(f"{'scenario':11} {'loop':8} {'controller':9} {'us/agent-step':>14} {'p95':>7} "
          f"{'x paper':>8} {'done [s]':>9} {'eff mean':>8} {'worst':>6} {'min pair':>9} "
          f"{'min bnd':>8} {'viol p/b':>9} {'never':>5} {'infeas':>6}")
    for r in rows:
        key = (r["scenario"], r["loop"])
        ratio = r["compute_per_agent_step_median"] / base[key] if key in base else None
        print(f"{r['scenario']:11} {r['loop']:8} {r['controller']:9} "
              f"{_fmt(r['compute_per_agent_step_median'], '', 1e6):>14} "
              f"{_fmt(r['compute_per_agent_step_p95'], '', 1e6):>7} {_fmt(ratio):>8} "
              f"{_fmt(r['completion_time']):>9} {_fmt(r['efficiency_mean']):>8} "
              f"{_fmt(r['efficiency_worst']):>6} {_fmt(r['min_pair_distance']):>9} "
              f"{_fmt(r['min_boundary_distance']):>8} "
              f"{r['pair_violation_samples']:>4}/{r['boundary_violation_samples']:<4} "
              f"{r['never_passed']:>5} {_fmt(r['infeasible_qp_steps']):>6}")


def plot(path: Path, rows: list[dict]) -> None:
    from matplotlib.figure import Figure

    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    several = len({r["loop"] for r in rows}) > 1
    runs = list(dict.fromkeys((r["controller"], r["loop"]) for r in rows))
    fig = Figure(figsize=(10, 4))
    left, right = fig.subplots(1, 2)
    width = 0.8 / len(runs)
    for k, run in enumerate(runs):
        x = np.arange(len(scenarios)) + k * width
        mine = {r["scenario"]: r for r in rows if (r["controller"], r["loop"]) == run}
        cost = [mine[s]["compute_per_agent_step_median"] * 1e6 if s in mine else np.nan
                for s in scenarios]
        done = [(mine[s]["completion_time"] or np.nan) if s in mine else np.nan
                for s in scenarios]
        label = f"{run[0]}, {run[1]}" if several else run[0]
        left.bar(x, cost, width, label=label)
        right.bar(x, done, width, label=label)
    for ax, label in ((left, "controller time per agent-step [us]"),
                      (right, "completion time [s]")):
        ax.set_xticks(np.arange(len(scenarios)) + 0.4 - width / 2, scenarios, rotation=20)
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    left.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-bench", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/bench"), help="output directory")
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS),
                        help="scenario names under config/ or paths")
    parser.add_argument("--controllers", nargs="+", default=list(CONTROLLERS),
                        choices=available_laws())
    parser.add_argument("--loops", nargs="+", default=["ideal"], choices=BENCH_LOOPS,
                        help="ideal (the scenario's loop) and/or harshest (the campaign's "
                             "harshest real loop; slow: every agent is an AgentCore)")
    parser.add_argument("--dt", type=float, help="integration step [s] (default: scenario)")
    parser.add_argument("--config", type=Path, default=Path("config"),
                        help="folder of the named scenarios")
    args = parser.parse_args(argv)
    rows = []
    try:
        paths = [Path(s) if s.endswith(".yaml") else args.config / f"{s}.yaml"
                 for s in args.scenarios]
        for path in paths:
            load_scenario(path)  # bad input fails before the long runs
        with tempfile.TemporaryDirectory() as tmp:
            for path in paths:
                for loop in args.loops:
                    for controller in args.controllers:
                        print(f"vtube-bench: {path.stem}, {loop} loop, with {controller} ...",
                              file=sys.stderr)
                        rows.append(run_one(path, controller,
                                            Path(tmp) / f"{path.stem}_{loop}_{controller}",
                                            args.dt, loop))
    except (ScenarioError, ValueError) as exc:
        print(f"vtube-bench: error: {exc}", file=sys.stderr)
        return 2
    print_table(rows)
    scale = scaling()
    exponent = growth_exponent(scale)
    print("\npaper's controller at scale (long 40 m wide tube):")
    for r in scale:
        print(f"  M = {r['agents']:5d}: {r['time_per_step'] * 1e3:8.3f} ms per step, "
              f"{r['peak_memory_bytes'] / 1e6:7.2f} MB allocated at peak")
    print(f"  fitted growth exponent: {exponent:.2f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(
        {"runs": rows, "scaling": scale, "growth_exponent": exponent}, indent=2) + "\n")
    plot(args.out / "bench.png", rows)
    print(f"\nwrote {args.out / 'bench.json'} and {args.out / 'bench.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
