"""Core speed benchmark (run with `make bench`; prints figures, asserts nothing).

* microseconds per ``swarm_velocities`` call at M = 20 (the paper's start), 100, 1000 and
  5000 agents on a jittered grid in a long, wide tube, and the fitted growth exponent;
* microseconds per ``velocity_command`` call with 20 neighbours in range;
* wall time of the batch simulator on the paper scenario (bag and report included).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from vtube_agent.controller import ControllerParams, swarm_velocities, velocity_command
from vtube_msgs_py.scenario import load_scenario
from vtube_sim.batch import simulate
from vtube_sim.bench import wide_swarm

ROOT = Path(__file__).resolve().parents[2]


def _per_call(fn, min_time=1.0):
    fn()
    calls, begin = 0, time.perf_counter()
    while time.perf_counter() - begin < min_time:
        fn()
        calls += 1
    return (time.perf_counter() - begin) / calls


def main() -> None:
    params = ControllerParams(0.5, 0.8)
    paper = load_scenario(ROOT / "config/paper_sim.yaml")
    print("swarm_velocities per call (one simulation step for all agents):")
    t20 = _per_call(lambda: swarm_velocities(paper.tube, params, paper.positions,
                                             paper.max_speeds))
    print(f"  M =    20 (paper start): {t20 * 1e6:9.1f} us")
    sizes, costs = [], []
    for m in (20, 100, 1000, 5000):
        tube, pos, vm = wide_swarm(m)
        cost = _per_call(lambda tube=tube, pos=pos, vm=vm: swarm_velocities(tube, params, pos, vm))
        sizes.append(m)
        costs.append(cost)
        print(f"  M = {m:5d} (wide tube):   {cost * 1e6:9.1f} us  ({cost / m * 1e6:.2f} us/agent)")
    slope = np.polyfit(np.log(sizes[1:]), np.log(costs[1:]), 1)[0]
    print(f"  fitted growth exponent over M = 100..5000: {slope:.2f} (M log M ~ 1.1)")
    tube, pos, vm = wide_swarm(21)
    centre = pos[10]
    near = pos[np.argsort(np.linalg.norm(pos - centre, axis=1))[1:21]]
    near = centre + 0.9 * (near - centre) / np.linalg.norm(near - centre, axis=1)[:, None] * \
        np.linspace(1.0, 1.4, 20)[:, None]
    tvc = _per_call(lambda: velocity_command(tube, params, centre, 1.0, near))
    print(f"velocity_command with 20 neighbours: {tvc * 1e6:.1f} us")
    with tempfile.TemporaryDirectory() as tmp:
        begin = time.perf_counter()
        summary = simulate(paper, Path(tmp) / "run", progress=False)
        wall = time.perf_counter() - begin
    print(f"batch, paper scenario: {wall:.1f} s wall for {summary['steps']} steps "
          f"({summary['completion_time']} s simulated to completion), "
          f"{summary['compute_time_per_step'] * 1e6:.1f} us controller time per step")


if __name__ == "__main__":
    main()
