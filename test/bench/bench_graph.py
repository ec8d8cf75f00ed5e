"""Live ROS 2 benchmark of the paper's 20-agent scenario (prints figures, asserts nothing).

For each case it runs ``vtube-launch config/paper_sim.yaml`` and prints, from the run's
summary: the control period per agent (median and p99), the pose-stamp-to-command latency
(median and p99), CPU and peak memory per process, and whether the run was complete and
safe, judged on the simulator's ground truth from the bag:

* one process per agent, the ideal sim (no latency, lag, noise or dropout);
* five agents per process (``make demo``);
* one process per agent with the sim at 30 ms latency, 5 % dropout and a 0.15 s response,
  agents told.

    .venv/bin/python test/bench/bench_graph.py [--cases per-agent demo real-loop]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from vtube_bringup.launch import Options, run

ROOT = Path(__file__).resolve().parents[2]
REAL_LOOP = ("sim.latency=0.03", "sim.dropout=0.05", "sim.response_time=0.15",
             "agents.latency_bound=0.03", "agents.response_time=0.15")
CASES = {
    "per-agent": ("one process per agent, ideal sim", Options(progress=False)),
    "demo": ("5 agents per process (make demo)",
             Options(progress=False, agents_per_process=5)),
    "real-loop": ("one process per agent, sim 30 ms + 5 % dropout + 0.15 s, agents told",
                  Options(progress=False, overrides=REAL_LOOP)),
}


def report(summary: dict) -> None:
    diags = summary["agent_diagnostics"]

    def stat(key):
        values = np.array([float(d[key]) for d in diags.values()])
        return f"median over agents {np.median(values):6.2f}, worst {values.max():6.2f}"

    print(f"  control period median [ms]: {stat('control_period_median_ms')}")
    print(f"  control period p99    [ms]: {stat('control_period_p99_ms')}")
    print(f"  stamp->command median [ms]: {stat('stamp_to_command_median_ms')}")
    print(f"  stamp->command p99    [ms]: {stat('stamp_to_command_p99_ms')}")
    print(f"  guard active [% of steps] : {stat('guard_active_percent')}")
    usage = summary["process_usage"]
    agents = {k: v for k, v in usage.items() if k.startswith("agent")}
    per = summary["agents_per_process"]
    cpu = np.array([v["cpu_percent"] for v in agents.values()])
    rss = np.array([v["peak_rss_mib"] for v in agents.values()])
    print(f"  agent processes: {len(agents)}, CPU {cpu.mean():.1f} % of a core each "
          f"({cpu.mean() / per:.1f} % per agent), peak RSS {rss.mean():.0f} MiB each")
    for name in ("sim", "recorder", "tube_server"):
        if name in usage:
            print(f"  {name}: CPU {usage[name]['cpu_percent']:.1f} %, "
                  f"peak RSS {usage[name]['peak_rss_mib']:.0f} MiB")
    total = cpu.sum() + sum(usage[n]["cpu_percent"] for n in ("sim", "recorder", "tube_server")
                            if n in usage)
    print(f"  all vtube processes: {total:.0f} % of one core (2 cores = 200 %)")
    print(f"  judged on {summary['judged_on']}: passed {summary['passed']}/{summary['agents']}, "
          f"completion {summary['completion_time']} s, min pair "
          f"{summary['min_pair_distance']:.3f} m (2 r_s = {2 * summary['safety_radius']:g}), "
          f"min boundary {summary['min_boundary_distance']:.3f} m (r_s = "
          f"{summary['safety_radius']:g}), violation samples "
          f"{summary['pair_violation_samples']} pair / "
          f"{summary['boundary_violation_samples']} boundary")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    args = parser.parse_args()
    for case in args.cases:
        label, opts = CASES[case]
        with tempfile.TemporaryDirectory() as tmp:
            code, summary = run(ROOT / "config/paper_sim.yaml", Path(tmp) / "run", opts)
            print(f"paper scenario live, {label} (exit {code}):", flush=True)
            report(summary)
            (Path(tmp) / "summary.json").write_text(json.dumps(summary))


if __name__ == "__main__":
    main()
