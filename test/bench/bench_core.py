"""Core speed benchmark (run with `make bench`; prints figures, asserts nothing).

* microseconds per swarm call of the paper's law (``law.commands`` for every agent) at
  M = 20 (the paper's start), 100, 1000 and 5000 agents on a jittered grid in a long, wide
  tube, and the fitted growth exponent;
* microseconds per single-agent call (``velocity_command``) with 20 neighbours in range,
  and per ``AgentCore`` step and pose frame (what a node does each period);
* vtube's own law against ``modified`` per call;
* wall time of the batch simulator on the paper scenario (bag and report included).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from vtube_agent.agent_core import AgentCore
from vtube_agent.hosting import AgentGroup
from vtube_agent.laws import make_law, velocity_command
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
    paper = load_scenario(ROOT / "config/paper_sim.yaml")
    law = make_law("modified", paper.tube, 0.5, 0.8)
    print("law.commands per call (one simulation step for all agents):")
    t20 = _per_call(lambda: law.commands(paper.positions, paper.max_speeds))
    print(f"  M =    20 (paper start): {t20 * 1e6:9.1f} us")
    sizes, costs = [], []
    for m in (20, 100, 1000, 5000):
        tube, pos, vm = wide_swarm(m)
        wide = make_law("modified", tube, 0.5, 0.8)
        cost = _per_call(lambda wide=wide, pos=pos, vm=vm: wide.commands(pos, vm))
        sizes.append(m)
        costs.append(cost)
        print(f"  M = {m:5d} (wide tube):   {cost * 1e6:9.1f} us  ({cost / m * 1e6:.2f} us/agent)")
    slope = np.polyfit(np.log(sizes[1:]), np.log(costs[1:]), 1)[0]
    print(f"  fitted growth exponent over M = 100..5000: {slope:.2f} (M log M ~ 1.1)")
    print("vtube's own law against modified, per call (the crowd's start: every agent has "
          "neighbours ahead):")
    crowd = load_scenario(ROOT / "config/crowd.yaml")
    for scenario, label in ((paper, "paper start"), (crowd, "crowd start")):
        cost = {}
        for name in ("modified", "vtube"):
            each = make_law(name, scenario.tube, scenario.safety_radius,
                            scenario.avoidance_radius)
            cost[name] = _per_call(lambda each=each, s=scenario: each.commands(s.positions,
                                                                               s.max_speeds))
        print(f"  M = {scenario.n_agents:4d} ({label}): modified {cost['modified'] * 1e6:.1f} "
              f"us, vtube {cost['vtube'] * 1e6:.1f} us ({cost['vtube'] / cost['modified']:.2f} x)")
    tube, pos, vm = wide_swarm(21)
    centre = pos[10]
    near = pos[np.argsort(np.linalg.norm(pos - centre, axis=1))[1:21]]
    near = centre + 0.9 * (near - centre) / np.linalg.norm(near - centre, axis=1)[:, None] * \
        np.linspace(1.0, 1.4, 20)[:, None]
    wide = make_law("modified", tube, 0.5, 0.8)
    tvc = _per_call(lambda: velocity_command(wide, centre, 1.0, near))
    print(f"velocity_command with 20 neighbours: {tvc * 1e6:.1f} us")
    core = AgentCore("agent_0", 3.0, 0.5, 0.8)
    core.set_tube(paper.tube)
    host = AgentGroup([core])
    clock = [0.0]

    def frame():
        clock[0] += 1 / 120
        core.on_own_pose(paper.positions[0], 0.0, "world", 0.0, clock[0])
        host.on_pose_frame(paper.positions, "world", 0.0, clock[0])

    tf = _per_call(frame)
    ts = _per_call(lambda: (frame(), host.step(clock[0])))
    print(f"AgentCore (a host of one): own pose and a 20-pose frame {tf * 1e6:.1f} us, "
          f"plus a step {(ts - tf) * 1e6:.1f} us")
    with tempfile.TemporaryDirectory() as tmp:
        begin = time.perf_counter()
        summary = simulate(paper, Path(tmp) / "run", progress=False)
        wall = time.perf_counter() - begin
    print(f"batch, paper scenario: {wall:.1f} s wall for {summary['steps']} steps "
          f"({summary['completion_time']} s simulated to completion), "
          f"{summary['compute_time_per_step'] * 1e6:.1f} us controller time per step")


if __name__ == "__main__":
    main()
