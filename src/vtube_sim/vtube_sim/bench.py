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

**Over several starts** (``--starts N``). A crowd's completion time is decided by its last
agent, and where that one gets held up can change by seconds when a start moves by a
millimetre (paper_sim, ideal loop, vtube: 40.9 to 43.4 s over five starts moved by at most
1 cm; the scenario as written gives 43.4). One run per scenario then ranks controllers by
luck. With ``--starts N`` each scenario is flown from N starts: the one written (start 0)
and N - 1 with every agent moved by up to ``--jitter`` per axis, uniformly at random with
start k's own seed (the same starts on any machine). The second table gives each
controller's mean, fastest and slowest completion over the starts and its worst distances,
and for ``vtube`` the margin to the best baseline (CBF-QP or ORCA) with no violation.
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
from vtube_msgs_py.scenario import ScenarioError, check_initial_positions, load_scenario
from vtube_msgs_py.tube import Tube
from vtube_sim.batch import simulate

SCENARIOS = ("paper_sim", "paper_lab", "zigzag", "neck", "sharp_turn")
CONTROLLERS = ("modified", "vtube", "cbf", "orca")
#: The loops ``--loops`` may name: the scenario's own (ideal) and the campaign's harshest.
BENCH_LOOPS = ("ideal", "harshest")

SCALE_SIZES = (20, 100, 500, 2000)
#: The baselines ``vtube`` is measured against over several starts.
BASELINES = ("cbf", "orca")
#: How far ``--starts`` moves each agent's start at most, per axis [m] (``--jitter``).
START_JITTER = 0.01


def jittered_start(scenario, start: int, jitter: float = START_JITTER):
    """The scenario flown from start ``start``: 0 as written; from 1 on, every agent moved
    by up to ``jitter`` [m] per axis, uniformly at random with seed ``start``.

    Raises:
        ScenarioError: a moved start breaks Assumption 1 (named, with the start).
    """
    if start == 0:
        return scenario
    rng = np.random.default_rng(start)
    positions = scenario.positions + rng.uniform(-jitter, jitter, scenario.positions.shape)
    try:
        check_initial_positions(scenario.tube, positions, scenario.safety_radius,
                                scenario.names)
    except ScenarioError as exc:
        raise ScenarioError(f"{scenario.source}: start {start} (--jitter {jitter:g} m): "
                            f"{exc}") from None
    return replace(scenario, positions=positions)


def run_one(scenario_path: Path, controller: str, out: Path, dt: float | None,
            loop: str = "ideal", start: int = 0, jitter: float = START_JITTER) -> dict:
    """One batch run and its benchmark metrics, in the ``ideal`` loop (the scenario's) or
    the ``harshest`` campaign loop (agents told its bounds), from start ``start`` (see
    :func:`jittered_start`)."""
    from vtube_sim.campaign import HARSHEST, LOOPS, _told

    scenario = jittered_start(load_scenario(scenario_path), start, jitter)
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
        "start": start, "agents": scenario.n_agents,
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


def over_starts(rows: list[dict]) -> list[dict]:
    """Each (scenario, loop, controller) over its starts: completion mean, fastest and
    slowest (None if some start left an agent behind), the worst distances and the
    violations summed; and for ``vtube``, ``vs_best_baseline``: its mean completion less
    the best mean of the baselines that had no violation on any start [s] (negative:
    sooner; None: no such baseline)."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["loop"], r["controller"]), []).append(r)
    out = []
    for (scenario, loop, controller), runs in groups.items():
        done = [r["completion_time"] for r in runs]
        finished = all(d is not None for d in done)
        out.append({
            "scenario": scenario, "loop": loop, "controller": controller,
            "starts": len(runs),
            "completion_mean": float(np.mean(done)) if finished else None,
            "completion_min": float(min(done)) if finished else None,
            "completion_max": float(max(done)) if finished else None,
            "min_pair_distance": min(r["min_pair_distance"] for r in runs),
            "min_boundary_distance": min(r["min_boundary_distance"] for r in runs),
            "violation_samples": sum(r["pair_violation_samples"]
                                     + r["boundary_violation_samples"] for r in runs),
            "never_passed": sum(r["never_passed"] for r in runs),
        })
    for row in out:
        if row["controller"] != "vtube" or row["completion_mean"] is None:
            continue
        safe = [b["completion_mean"] for b in out
                if (b["scenario"], b["loop"]) == (row["scenario"], row["loop"])
                and b["controller"] in BASELINES and b["violation_samples"] == 0
                and b["completion_mean"] is not None]
        row["vs_best_baseline"] = row["completion_mean"] - min(safe) if safe else None
    return out


def print_starts(rows: list[dict]) -> None:
    print(f"\nover starts: {'scenario':14} {'loop':8} {'controller':9} {'starts':>6} "
          f"{'mean [s]':>8} {'fastest':>7} {'slowest':>7} {'min pair':>8} {'min bnd':>7} "
          f"{'viol':>5} {'vs best safe baseline':>22}")
    for r in rows:
        versus = r.get("vs_best_baseline")
        print(f"             {r['scenario']:14} {r['loop']:8} {r['controller']:9} "
              f"{r['starts']:>6} {_fmt(r['completion_mean'], digits=4):>8} "
              f"{_fmt(r['completion_min'], digits=4):>7} "
              f"{_fmt(r['completion_max'], digits=4):>7} {_fmt(r['min_pair_distance']):>8} "
              f"{_fmt(r['min_boundary_distance']):>7} {r['violation_samples']:>5} "
              f"{'' if versus is None else f'{versus:+.2f} s':>22}")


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
    base = {(r["scenario"], r["loop"], r["start"]): r["compute_per_agent_step_median"]
            for r in rows if r["controller"] == "modified"}
    print(f"{'scenario':11} {'loop':8} {'controller':9} {'start':>5} {'us/agent-step':>14} "
          f"{'p95':>7} "
          f"{'x paper':>8} {'done [s]':>9} {'eff mean':>8} {'worst':>6} {'min pair':>9} "
          f"{'min bnd':>8} {'viol p/b':>9} {'never':>5} {'infeas':>6}")
    for r in rows:
        key = (r["scenario"], r["loop"], r["start"])
        ratio = r["compute_per_agent_step_median"] / base[key] if key in base else None
        print(f"{r['scenario']:11} {r['loop']:8} {r['controller']:9} {r['start']:>5} "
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
    parser.add_argument("--starts", type=int, default=1,
                        help="fly each scenario from this many starts: the one written and "
                             "the rest moved by up to --jitter (default 1)")
    parser.add_argument("--jitter", type=float, default=START_JITTER,
                        help=f"largest move of a start per axis [m] (default {START_JITTER:g})")
    args = parser.parse_args(argv)
    rows = []
    try:
        if args.starts < 1:
            raise ValueError(f"--starts: must be at least 1, got {args.starts}")
        if not np.isfinite(args.jitter) or args.jitter < 0:
            raise ValueError(f"--jitter: must be finite and >= 0, got {args.jitter}")
        paths = [Path(s) if s.endswith(".yaml") else args.config / f"{s}.yaml"
                 for s in args.scenarios]
        for path in paths:  # bad input fails before the long runs
            scenario = load_scenario(path)
            for start in range(args.starts):
                jittered_start(scenario, start, args.jitter)
        with tempfile.TemporaryDirectory() as tmp:
            for path in paths:
                for loop in args.loops:
                    for controller in args.controllers:
                        for start in range(args.starts):
                            print(f"vtube-bench: {path.stem}, {loop} loop, with {controller}"
                                  f", start {start} ...", file=sys.stderr)
                            rows.append(run_one(
                                path, controller,
                                Path(tmp) / f"{path.stem}_{loop}_{controller}_{start}",
                                args.dt, loop, start, args.jitter))
    except (ScenarioError, ValueError) as exc:
        print(f"vtube-bench: error: {exc}", file=sys.stderr)
        return 2
    print_table(rows)
    starts = over_starts(rows)
    if args.starts > 1:
        print_starts(starts)
    scale = scaling()
    exponent = growth_exponent(scale)
    print("\npaper's controller at scale (long 40 m wide tube):")
    for r in scale:
        print(f"  M = {r['agents']:5d}: {r['time_per_step'] * 1e3:8.3f} ms per step, "
              f"{r['peak_memory_bytes'] / 1e6:7.2f} MB allocated at peak")
    print(f"  fitted growth exponent: {exponent:.2f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(
        {"runs": rows, "over_starts": starts, "scaling": scale, "growth_exponent": exponent},
        indent=2) + "\n")
    plot(args.out / "bench.png", [r for r in rows if r["start"] == 0])
    print(f"\nwrote {args.out / 'bench.json'} and {args.out / 'bench.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
