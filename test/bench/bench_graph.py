"""Live ROS 2 benchmark of the paper's 20-agent scenario (prints figures, asserts nothing).

For each hosting choice (one process per agent, then five agents per process) it runs
``vtube-launch config/paper_sim.yaml`` and prints, from the run's summary: the control
period per agent (median and p99), the pose-stamp-to-command latency (median and p99),
CPU and peak memory per process, and whether the run was complete and safe (judged from
the bag by the report).

    .venv/bin/python test/bench/bench_graph.py [--agents-per-process 1 5]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from vtube_sim.launch import run

ROOT = Path(__file__).resolve().parents[2]


def report(summary: dict) -> None:
    diags = summary["agent_diagnostics"]

    def stat(key):
        values = np.array([float(d[key]) for d in diags.values()])
        return f"median over agents {np.median(values):6.2f}, worst {values.max():6.2f}"

    print(f"  control period median [ms]: {stat('control_period_median_ms')}")
    print(f"  control period p99    [ms]: {stat('control_period_p99_ms')}")
    print(f"  stamp->command median [ms]: {stat('stamp_to_command_median_ms')}")
    print(f"  stamp->command p99    [ms]: {stat('stamp_to_command_p99_ms')}")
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
    print(f"  passed {summary['passed']}/{summary['agents']}, completion "
          f"{summary['completion_time']} s, min pair {summary['min_pair_distance']:.3f} m "
          f"(2 r_s = {2 * summary['safety_radius']:g}), min boundary "
          f"{summary['min_boundary_distance']:.3f} m (r_s = {summary['safety_radius']:g}), "
          f"violation samples {summary['pair_violation_samples']} pair / "
          f"{summary['boundary_violation_samples']} boundary")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--agents-per-process", type=int, nargs="+", default=[1, 5])
    args = parser.parse_args()
    for per in args.agents_per_process:
        with tempfile.TemporaryDirectory() as tmp:
            code, summary = run(ROOT / "config/paper_sim.yaml", Path(tmp) / "run",
                                progress=False, agents_per_process=per)
            print(f"paper scenario live, {per} agent(s) per process (exit {code}):")
            report(summary)
            (Path(tmp) / "summary.json").write_text(json.dumps(summary))


if __name__ == "__main__":
    main()
