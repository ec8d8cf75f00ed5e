"""``vtube-campaign``: every scenario under a matrix of real loops, judged from the bags.

Room: benchmark. Each cell is one batch run (``vtube_sim.batch``: the agents are the same
``AgentCore`` as the agent node, fed by the motion capture model) whose bag is judged by
``vtube_analysis`` on the true positions. Agents are told the true bounds of their loop
(``latency_bound`` = the latency, ``response_time`` = the vehicles'). Prints a table (min
pair / ``2 r_s``, min boundary / ``r_s``, completion against the ideal run, violation
samples), writes ``OUT/campaign.json`` and draws ``OUT/campaign.png``.

The mismatch study flies scenarios with agents told 20 ms and 0.1 s while the truth is
worse, with stamps that show none of the latency (``stamp_delay`` = latency, as when the
motion capture is stamped on arrival): how much margin is lost.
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
import yaml

from vtube_agent.laws import law_class
from vtube_msgs_py.scenario import ScenarioError, faults_from_list, load_scenario

#: The loops of the campaign, by name: ``sim`` keys over the scenario's own.
LOOPS = {
    "ideal": {},
    "50 Hz": {"control_rate": 50.0, "mocap_rate": 120.0},
    "50 Hz + 20 ms": {"control_rate": 50.0, "mocap_rate": 120.0, "latency": 0.02},
    "50 Hz + 50 ms + 0.1 s": {"control_rate": 50.0, "mocap_rate": 120.0, "latency": 0.05,
                              "response_time": 0.1},
    "50 Hz + 30 ms + 0.25 s + 5 mm + 10 % + 1 s": {
        "control_rate": 50.0, "mocap_rate": 120.0, "latency": 0.03, "response_time": 0.25,
        "noise_std": 0.005, "dropout": 0.1, "start_spread": 1.0},
}
#: The harshest loop of the campaign.
HARSHEST = "50 Hz + 30 ms + 0.25 s + 5 mm + 10 % + 1 s"
#: What the agents are told in the mismatch study, and the truths it flies.
TOLD = {"latency_bound": 0.02, "response_time": 0.1}
MISMATCH_LATENCY = (0.02, 0.05, 0.08, 0.12, 0.2, 0.3)
MISMATCH_RESPONSE = (0.1, 0.2, 0.3, 0.5, 0.8)
#: Truths of a model the agents do not have: second-order vehicles (a damped velocity loop)
#: with the response time agents are told, at these damping ratios.
MISMATCH_SECOND_ORDER = (1.0, 0.7, 0.4)
#: The loop of the fault cells (``--faults``): the lab's, its vehicles stopping on a command
#: older than the agents' ``command_timeout`` (their failsafe, as the live sim's).
FAULT_LOOP = {"control_rate": 50.0, "mocap_rate": 120.0, "latency": 0.02, "cmd_timeout": 0.2}
#: The law whose ideal runs every law's completion is also compared with.
PAPER_LAW = "modified"
#: Targets of the campaign: no sample inside, every agent passes, and at most
#: this much slower than the ideal run.
COMPLETION_TARGET = 1.3


def _told(loop: dict) -> dict:
    """What agents are told about a loop: its true bounds."""
    return {"latency_bound": loop.get("latency", 0.0),
            "response_time": loop.get("response_time", 0.0),
            "command_latency": loop.get("command_latency", 0.0)}


def run_cell(path: str, name: str, loop: dict, told: dict, law: str | None, out: str,
             faults: tuple = ()) -> dict:
    """One batch run (with ``law``, or the scenario's; with ``faults`` instead of the
    scenario's, as ``faults`` entries); its figures, judged from its bag."""
    from vtube_sim.batch import simulate

    scenario = load_scenario(path)
    scenario = replace(scenario, agent=replace(scenario.agent, **told))
    if faults:
        # Twice the scenario's duration: the living may take the long way round (a run
        # ends once they have arrived or settled).
        scenario = replace(scenario, faults=faults_from_list(list(faults), scenario.names))
        loop = {**loop, "duration": 2.0 * scenario.duration}
    begin = time.perf_counter()
    # A cell's figures would go with its temporary directory: none are drawn.
    s = simulate(scenario, Path(out), progress=False, loop=replace(scenario.sim, **loop),
                 law=law, figures=False)
    r_s = scenario.safety_radius
    return {
        "scenario": Path(path).stem, "law": law or scenario.law, "loop": name, "sim": loop,
        "told": told,
        "agents": s["agents"], "passed": s["passed"], "completion_time": s["completion_time"],
        "min_pair_ratio": s["min_pair_distance"] / (2 * r_s),
        "min_boundary_ratio": s["min_boundary_distance"] / r_s,
        "pair_violation_samples": s["pair_violation_samples"],
        "boundary_violation_samples": s["boundary_violation_samples"],
        # The whole flight: every pair and the airspace's walls from the first pose to the
        # last, after arrival too; when all were at rest, how many parked.
        "flight_min_pair_ratio": s["flight_min_pair_distance"] / (2 * r_s),
        "flight_min_boundary_ratio": s["flight_min_boundary_distance"] / r_s,
        "flight_pair_violation_samples": s["flight_pair_violation_samples"],
        "flight_boundary_violation_samples": s["flight_boundary_violation_samples"],
        "rest_time": s["rest_time"], "parked": s["parked"],
        "never_arrived": s["never_arrived"], "dead": sorted({f.agent for f in scenario.faults
                                                             if f.duration is None}),
        "judged_on": s["judged_on"], "wall_time": time.perf_counter() - begin,
    }


def scenario_files(folder: Path) -> list[Path]:
    """Every file of a folder that is a whole scenario (tube-only files are left out)."""
    out = []
    for path in sorted(folder.glob("*.yaml")):
        data = yaml.safe_load(path.read_text())
        if isinstance(data, dict) and "agents" in data:
            out.append(path)
    return out


def campaign_jobs(paths, loops, hosting: dict | None = None,
                  laws: list | None = None) -> list[tuple]:
    """The cells, for each law of ``laws`` (None: each scenario's own); ``hosting`` (e.g.
    ``{"agents_per_process": 5}``) joins every real loop."""
    hosting = hosting or {}
    return [(str(p), name, {**LOOPS[name], **(hosting if LOOPS[name] else {})},
             _told(LOOPS[name]), law) for law in (laws or [None]) for p in paths
            for name in loops]


def mismatch_jobs(path: Path, hosting: dict | None = None,
                  law: str | None = None) -> list[tuple]:
    """Told 20 ms and 0.1 s (a first-order lag); the truth worse in one bound at a time,
    or second order with the told response time; stamps blind."""
    base = {"control_rate": 50.0, "mocap_rate": 120.0, **(hosting or {})}
    jobs = []
    for latency in MISMATCH_LATENCY:
        loop = {**base, "latency": latency, "stamp_delay": latency,
                "response_time": TOLD["response_time"]}
        jobs.append((str(path), f"latency {latency * 1e3:g} ms", loop, TOLD, law))
    for response in MISMATCH_RESPONSE:
        loop = {**base, "latency": TOLD["latency_bound"],
                "stamp_delay": TOLD["latency_bound"], "response_time": response}
        jobs.append((str(path), f"response {response:g} s", loop, TOLD, law))
    for damping in MISMATCH_SECOND_ORDER:
        loop = {**base, "latency": TOLD["latency_bound"], "stamp_delay": TOLD["latency_bound"],
                "response_time": TOLD["response_time"], "vehicle": "second_order",
                "damping": damping}
        jobs.append((str(path), f"2nd order zeta {damping:g}", loop, TOLD, law))
    return jobs


def fault_jobs(paths, hosting: dict | None = None, laws: list | None = None) -> list[tuple]:
    """For each scenario, its front row and its back row dead mid-flight (:data:`FAULTS`):
    the quarter of its agents farthest along the tube at the start, or the quarter
    farthest behind, their links down for good at :func:`fault_time`."""
    jobs = []
    for law in laws or [None]:
        for p in paths:
            scenario = load_scenario(p)
            order = np.argsort(-scenario.tube.progress(scenario.positions), kind="stable")
            row = max(1, scenario.n_agents // 4)
            at = fault_time(scenario)
            for which, agents in (("front", order[:row]), ("back", order[-row:])):
                faults = tuple({"agent": scenario.names[i], "at": at} for i in sorted(agents))
                jobs.append((str(p), f"{which} row ({row}) dead at {at:g} s",
                             {**FAULT_LOOP, **(hosting or {})}, _told(FAULT_LOOP), law,
                             faults))
    return jobs


def fault_time(scenario) -> float:
    """When a fault cell's row dies: a fifth of the way along the tube at the agents'
    median speed, to a tenth of a second [s]."""
    length = float(scenario.tube.centreline_cumulative[-1])
    return round(0.2 * length / float(np.median(scenario.max_speeds)), 1)


def _run_job(job: tuple, out: str) -> dict:
    """One job ``(path, name, loop, told, law[, faults])`` run into ``out``."""
    path, name, loop, told, law, *faults = job
    return run_cell(path, name, loop, told, law, out, *faults)


def run_all(jobs: list[tuple], workers: int, tmp: Path) -> list[dict]:
    outs = [str(tmp / f"run{k}") for k in range(len(jobs))]
    if workers <= 1:
        return [_run_job(job, out) for job, out in zip(jobs, outs, strict=True)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_run_job, job, out) for job, out in zip(jobs, outs, strict=True)]
        return [f.result() for f in futures]


def add_ratios(rows: list[dict]) -> None:
    """Each row's completion over its scenario's ideal run with the same law
    (``completion_ratio``) and with the paper's law (``paper_ratio``, where it flew)."""
    ideal = {(r["scenario"], r["law"]): r["completion_time"] for r in rows
             if r["loop"] == "ideal"}
    for r in rows:
        for key, law in (("completion_ratio", r["law"]), ("paper_ratio", PAPER_LAW)):
            base = ideal.get((r["scenario"], law))
            r[key] = (r["completion_time"] / base
                      if base and r["completion_time"] is not None else None)


def _f(x, digits=3):
    return "-" if x is None else f"{x:.{digits}f}"


def print_table(rows: list[dict]) -> None:
    """In the tube (pair, boundary, completion) and over the whole flight (pair, walls,
    violations, time to rest, parked)."""
    print(f"{'scenario':11} {'law':8} {'loop':44} {'pair/2r_s':>9} {'bnd/r_s':>8} {'done [s]':>9} "
          f"{'x ideal':>8} {'viol p/b':>9} {'passed':>7} | {'flight pair':>11} "
          f"{'walls':>6} {'viol p/b':>9} {'rest [s]':>8} {'parked':>6}")
    for r in rows:
        parked = "-" if r["parked"] is None else str(r["parked"])
        print(f"{r['scenario']:11} {r['law']:8} {r['loop']:44} {_f(r['min_pair_ratio']):>9} "
              f"{_f(r['min_boundary_ratio']):>8} {_f(r['completion_time'], 2):>9} "
              f"{_f(r.get('completion_ratio'), 2):>8} "
              f"{r['pair_violation_samples']:>4}/{r['boundary_violation_samples']:<4} "
              f"{r['passed']:>3}/{r['agents']:<3} | {_f(r['flight_min_pair_ratio']):>11} "
              f"{_f(r['flight_min_boundary_ratio']):>6} "
              f"{r['flight_pair_violation_samples']:>4}/"
              f"{r['flight_boundary_violation_samples']:<4} {_f(r['rest_time'], 2):>8} "
              f"{parked:>6}")


def print_faults(rows: list[dict]) -> None:
    """The fault cells: the whole flight (every body, the dead too) and the living: how
    many arrived, and why the others did not."""
    print(f"{'scenario':15} {'law':8} {'fault':24} {'flight pair':>11} {'walls':>6} "
          f"{'viol p/b':>9} {'living arrived':>14} {'rest [s]':>8}  never arrived (living)")
    for r in rows:
        living = r["agents"] - len(r["dead"])
        stuck = {n: why for n, why in r["never_arrived"].items() if n not in r["dead"]}
        print(f"{r['scenario']:15} {r['law']:8} {r['loop']:24} "
              f"{_f(r['flight_min_pair_ratio']):>11} {_f(r['flight_min_boundary_ratio']):>6} "
              f"{r['flight_pair_violation_samples']:>4}/"
              f"{r['flight_boundary_violation_samples']:<4} "
              f"{living - len(stuck):>6}/{living:<7} {_f(r['rest_time'], 2):>8}  "
              f"{', '.join(f'{n}: {w}' for n, w in stuck.items()) or '-'}")
    bad = [r for r in rows if r["flight_pair_violation_samples"]
           or r["flight_boundary_violation_samples"]
           or set(r["never_arrived"]) - set(r["dead"])]
    print(f"all {len(rows)} fault cells: no sample inside, every living agent arrived"
          if not bad else "\n".join(f"TARGET MISSED: {r['scenario']}, {r['law']}, {r['loop']}"
                                    for r in bad))


def verdict(rows: list[dict]) -> str:
    bad = [r for r in rows if r["pair_violation_samples"] or r["boundary_violation_samples"]
           or r["passed"] < r["agents"] or (r.get("completion_ratio") or 0) > COMPLETION_TARGET]
    worst_pair = min(rows, key=lambda r: r["min_pair_ratio"])
    worst_bnd = min(rows, key=lambda r: r["min_boundary_ratio"])
    worst_flight = min(rows, key=lambda r: min(r["flight_min_pair_ratio"],
                                               r["flight_min_boundary_ratio"]))
    slowest = max((r for r in rows if r.get("completion_ratio")),
                  key=lambda r: r["completion_ratio"], default=None)
    # Without the ideal loop there is nothing to compare completion with.
    speed = "no ideal loop to compare completion with" if slowest is None else \
        f"slowest {slowest['completion_ratio']:.2f} x ideal ({slowest['scenario']}, " \
        f"{slowest['loop']})"
    lines = [f"worst min pair {worst_pair['min_pair_ratio']:.3f} x 2 r_s "
             f"({worst_pair['scenario']}, {worst_pair['loop']}); worst min boundary "
             f"{worst_bnd['min_boundary_ratio']:.3f} x r_s ({worst_bnd['scenario']}, "
             f"{worst_bnd['loop']}); {speed}",
             f"whole flight, worst cell: {worst_flight['scenario']}, {worst_flight['loop']}: "
             f"min pair {worst_flight['flight_min_pair_ratio']:.3f} x 2 r_s, min walls "
             f"{worst_flight['flight_min_boundary_ratio']:.3f} x r_s, violations "
             f"{worst_flight['flight_pair_violation_samples']}/"
             f"{worst_flight['flight_boundary_violation_samples']}"]
    if bad:
        lines += [f"TARGET MISSED: {r['scenario']}, {r['loop']}" for r in bad]
    else:
        lines.append(f"all {len(rows)} cells: no sample inside 2 r_s or r_s, every agent "
                     f"passed, completion at most {COMPLETION_TARGET} x ideal")
    return "\n".join(lines)


def compare(rows: list[dict]) -> str:
    """Each other law against the paper's, cell by cell: where it is slower, and its
    completion over the paper law's ideal run."""
    paper = {(r["scenario"], r["loop"]): r for r in rows if r["law"] == PAPER_LAW}
    lines = []
    for law in dict.fromkeys(r["law"] for r in rows if r["law"] != PAPER_LAW):
        mine = [r for r in rows if r["law"] == law and (r["scenario"], r["loop"]) in paper]
        if not mine:
            continue
        slower = [r for r in mine if r["completion_time"] is None
                  or (paper[r["scenario"], r["loop"]]["completion_time"] or np.inf)
                  < r["completion_time"]]
        worst = max((r for r in mine if r["paper_ratio"] is not None),
                    key=lambda r: r["paper_ratio"], default=None)
        lines.append(f"{law} against {PAPER_LAW}: slower in {len(slower)} of {len(mine)} "
                     f"cells" + "".join(
                         f"\n  {r['scenario']}, {r['loop']}: {_f(r['completion_time'], 2)} s "
                         f"against {_f(paper[r['scenario'], r['loop']]['completion_time'], 2)}"
                         f" s" for r in slower))
        if worst is not None:
            lines.append(f"  slowest against {PAPER_LAW}'s ideal run: "
                         f"{worst['paper_ratio']:.2f} x ({worst['scenario']}, {worst['loop']})")
    return "\n".join(lines)


def plot(path: Path, rows: list[dict], mismatch: list[dict]) -> None:
    from matplotlib.figure import Figure

    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    several = len({r["law"] for r in rows}) > 1
    loops = list(dict.fromkeys((r["law"], r["loop"]) for r in rows))
    fig = Figure(figsize=(12, 8.5 if mismatch else 5.5))
    grid = fig.add_gridspec(2 if mismatch else 1, 2)
    width = 0.8 / len(loops)
    for col, (key, label) in enumerate((("min_pair_ratio", "min pair / 2 r_s"),
                                        ("min_boundary_ratio", "min boundary / r_s"))):
        ax = fig.add_subplot(grid[0, col])
        for k, loop in enumerate(loops):
            vals = [next((r[key] for r in rows if r["scenario"] == s
                          and (r["law"], r["loop"]) == loop), np.nan) for s in scenarios]
            ax.bar(np.arange(len(scenarios)) + k * width, vals, width,
                   label=f"{loop[0]}: {loop[1]}" if several else loop[1])
        ax.axhline(1.0, color="tab:red", ls="--", lw=1)
        ax.set_xticks(np.arange(len(scenarios)) + 0.4 - width / 2, scenarios, rotation=20)
        ax.set_ylabel(label)
        ax.set_ylim(0.8, None)
        if col == 0:
            ax.legend(fontsize=7, loc="lower left")
    if mismatch:
        for col, (prefix, unit, scale) in enumerate((("latency", "true latency [ms]", 1e3),
                                                     ("response", "true response time [s]",
                                                      1.0))):
            ax = fig.add_subplot(grid[1, col])
            for name in dict.fromkeys(r["scenario"] for r in mismatch):
                sel = [r for r in mismatch if r["loop"].startswith(prefix)
                       and r["scenario"] == name]
                x = [(r["sim"]["latency"] if prefix == "latency"
                      else r["sim"]["response_time"]) * scale for r in sel]
                ax.plot(x, [r["min_pair_ratio"] for r in sel], "o-",
                        label=f"{name}: min pair / 2 r_s")
                ax.plot(x, [r["min_boundary_ratio"] for r in sel], "s--",
                        label=f"{name}: min boundary / r_s")
            ax.axhline(1.0, color="tab:red", ls="--", lw=1)
            told = TOLD["latency_bound"] * 1e3 if prefix == "latency" else \
                TOLD["response_time"]
            ax.axvline(told, color="0.5", ls=":", lw=1, label="told")
            ax.set_xlabel(unit)
            ax.set_title("agents told 20 ms and 0.1 s; stamps show no latency", fontsize=9)
            ax.legend(fontsize=7)
            ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-campaign", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/campaign"),
                        help="output directory (default runs/campaign)")
    parser.add_argument("--config", type=Path, default=Path("config"),
                        help="folder of the scenarios (default config)")
    parser.add_argument("--scenarios", nargs="+", help="scenario names or paths (default: "
                        "every scenario of --config)")
    parser.add_argument("--laws", nargs="+", metavar="LAW",
                        help="fly every cell with each of these laws, side by side "
                             f"(default: each scenario's own; e.g. {PAPER_LAW} vtube)")
    parser.add_argument("--loops", nargs="+", choices=list(LOOPS), default=list(LOOPS),
                        help="loops to fly (default: all)")
    parser.add_argument("--mismatch", nargs="+", default=["paper_sim", "crowd"],
                        help="scenarios of the mismatch study ('none': skip it)")
    parser.add_argument("--faults", action="store_true",
                        help="also fly each scenario with its front row and with its back "
                             "row dead mid-flight, and judge every living agent")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="runs in parallel (default: one per core)")
    parser.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                        help="real loops: K agents per process, stepped together at one "
                             "control phase (default 1: each agent its own)")
    args = parser.parse_args(argv)
    try:
        paths = ([Path(s) if s.endswith(".yaml") else args.config / f"{s}.yaml"
                  for s in args.scenarios] if args.scenarios else scenario_files(args.config))
        for path in paths:
            load_scenario(path)  # bad input fails before the long runs
        mismatch_paths = [] if args.mismatch == ["none"] else [
            Path(m) if m.endswith(".yaml") else args.config / f"{m}.yaml"
            for m in args.mismatch]
        for path in mismatch_paths:
            load_scenario(path)
        for law in args.laws or []:
            law_class(law)
        if args.jobs < 1:
            raise ValueError(f"--jobs: must be >= 1, got {args.jobs}")
        if args.agents_per_process < 1:
            raise ValueError(f"--agents-per-process: must be >= 1, got "
                             f"{args.agents_per_process}")
    except (ScenarioError, ValueError, OSError) as exc:
        print(f"vtube-campaign: error: {exc}", file=sys.stderr)
        return 2
    begin = time.perf_counter()
    hosting = {"agents_per_process": args.agents_per_process} \
        if args.agents_per_process > 1 else {}
    jobs = campaign_jobs(paths, args.loops, hosting, args.laws)
    extra = [job for law in (args.laws or [None]) for path in mismatch_paths
             for job in mismatch_jobs(path, hosting, law)]
    faulty = fault_jobs(paths, hosting, args.laws) if args.faults else []
    print(f"vtube-campaign: {len(jobs)} cells, {len(faulty)} fault cells and {len(extra)} "
          f"mismatch runs on {args.jobs} worker(s) ...", file=sys.stderr)
    with tempfile.TemporaryDirectory() as tmp:
        results = run_all(jobs + faulty + extra, args.jobs, Path(tmp))
    rows = results[:len(jobs)]
    faults = results[len(jobs):len(jobs) + len(faulty)]
    mismatch = results[len(jobs) + len(faulty):]
    add_ratios(rows)
    print_table(rows)
    for law in dict.fromkeys(r["law"] for r in rows):
        print(f"\n{law}:" if args.laws else "")
        print(verdict([r for r in rows if r["law"] == law]))
    if args.laws and len(args.laws) > 1:
        print("\n" + compare(rows))
    if mismatch:
        print("\nmismatch: agents told latency_bound 20 ms, response_time 0.1 s; stamps "
              "show none of the latency")
        for r in mismatch:
            print(f"  {r['scenario']:10} {r['law']:8} {r['loop']:16} min pair "
                  f"{_f(r['min_pair_ratio'])} x 2 r_s, min boundary "
                  f"{_f(r['min_boundary_ratio'])} x r_s, violations "
                  f"{r['pair_violation_samples']}/{r['boundary_violation_samples']}, passed "
                  f"{r['passed']}/{r['agents']}")
    if faults:
        print(f"\nfaults: {FAULT_LOOP}")
        print_faults(faults)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "campaign.json").write_text(json.dumps(
        {"cells": rows, "faults": faults, "mismatch": mismatch, "told_in_mismatch": TOLD,
         "wall_time": time.perf_counter() - begin}, indent=2) + "\n")
    plot(args.out / "campaign.png", rows, mismatch)
    print(f"\nwrote {args.out / 'campaign.json'} and {args.out / 'campaign.png'} "
          f"({time.perf_counter() - begin:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
