"""Offline batch simulator (``vtube-batch``): forward-Euler single integrators driven by
the paper's ``swarm_velocities`` (laws ``modified``, ``panel``) or a baseline (``cbf``,
``orca``), recorded to a rosbag2 and reported with the same code as ``vtube-report``.

Room: simulation and I/O; the maths is in ``vtube_agent.controller``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vtube_agent.controller import LAWS, ControllerParams, check_tube, swarm_velocities
from vtube_msgs_py.conversions import (
    position_to_pose_stamped,
    seconds_to_time,
    tube_to_polygon,
    velocity_to_twist,
)
from vtube_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from vtube_msgs_py.tube import TubeError
from vtube_sim.bag import TUBE_TOPIC, BagError, BagWriter, qos_metadata
from vtube_sim.kinematics import single_integrator_step
from vtube_sim.report import summary_line, write_report

#: Rate at which poses and commands are recorded [Hz].
RECORD_RATE = 100.0
#: Time the simulation goes on after every agent has passed [s].
FINISH_MARGIN = 1.0
#: Every control law the batch simulator runs.
CONTROLLERS = (*LAWS, "cbf", "orca")


def make_policy(scenario: Scenario, law: str, dt: float):
    """``(policy, stats)``: ``policy(positions, arrived, velocities) -> commands (M, 2)`` for
    a control law, and a dict of counters it updates (e.g. infeasible CBF-QPs)."""
    settings = dict(scenario.controller)
    tube, speeds = scenario.tube, scenario.max_speeds
    if law not in CONTROLLERS:
        raise ValueError(f"--controller: must be one of {CONTROLLERS}, got {law!r}")
    if law in LAWS:
        settings["law"] = law
    else:
        settings.pop("law", None)  # a baseline: the gains only serve the tube check
    params = ControllerParams.from_settings(scenario.safety_radius, scenario.avoidance_radius,
                                            settings)
    check_tube(tube, params)
    stats = {}
    reach = scenario.avoidance_radius + scenario.safety_radius
    if law in LAWS:
        def policy(p, arrived, velocities):
            return swarm_velocities(tube, params, p, speeds, arrived)
    elif law == "cbf":
        from vtube_sim.baselines import CbfQp, nominal_velocities
        cbf = CbfQp(tube, scenario.safety_radius, reach)
        stats["infeasible_qp_steps"] = 0

        def policy(p, arrived, velocities):
            v, failed = cbf.filter(p, nominal_velocities(tube, p, speeds, arrived), speeds,
                                   ~arrived)
            stats["infeasible_qp_steps"] += int(failed.sum())
            return v
    else:
        from vtube_sim.baselines import Orca, nominal_velocities
        orca = Orca(tube, scenario.safety_radius, speeds, dt, reach)

        def policy(p, arrived, velocities):
            return orca.filter(p, velocities, nominal_velocities(tube, p, speeds, arrived),
                               ~arrived)
    return policy, stats


def simulate(scenario: Scenario, out: Path, duration: float | None = None,
             dt: float | None = None, law: str | None = None, progress: bool = True) -> dict:
    """Run the scenario, write ``out/bag`` and the report; return the summary.

    Stops at ``duration`` or ``FINISH_MARGIN`` after every agent has passed.

    Raises:
        ValueError: bad parameters or a tube the controller cannot use.
        BagError: ``out/bag`` exists.
    """
    duration = scenario.duration if duration is None else duration
    dt = scenario.dt if dt is None else dt
    for name, value in (("duration", duration), ("dt", dt)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"--{name}: must be finite and > 0, got {value}")
    law = law or scenario.controller.get("law", "modified")
    policy, stats = make_policy(scenario, law, dt)
    tube = scenario.tube
    out.mkdir(parents=True, exist_ok=True)
    bag_path = out / "bag"
    record_every = max(1, int(round(1.0 / (RECORD_RATE * dt))))
    steps = int(np.ceil(duration / dt - 1e-9))
    p = np.array(scenario.positions, dtype=float)
    arrived = np.zeros(len(p), bool)
    compute, calls, done_at = 0.0, 0, None
    step_times = []
    v = np.zeros_like(p)
    policy(p, arrived, v)  # compile or load the kernel first
    with BagWriter(bag_path) as bag:
        bag.add_topic(TUBE_TOPIC, "geometry_msgs/msg/PolygonStamped", qos_metadata(latched=True))
        for name in scenario.names:
            bag.add_topic(f"/{name}/pose", "geometry_msgs/msg/PoseStamped",
                          qos_metadata(latched=False, reliable=False, depth=5))
            bag.add_topic(f"/{name}/cmd_vel", "geometry_msgs/msg/Twist")
        bag.write(TUBE_TOPIC, 0, tube_to_polygon(tube, seconds_to_time(0.0)))
        bar = tqdm(total=steps, unit="step", disable=not progress or None, file=sys.stderr,
                   mininterval=0.5, desc="vtube-batch")
        for step in range(steps + 1):
            t = step * dt
            begin = time.perf_counter()
            v = policy(p, arrived, v)
            elapsed = time.perf_counter() - begin
            compute += elapsed
            step_times.append(elapsed)
            calls += 1
            if step % record_every == 0 or step == steps:
                stamp_ns = int(round(t * 1e9))
                stamp = seconds_to_time(t)
                for a, name in enumerate(scenario.names):
                    bag.write(f"/{name}/pose", stamp_ns,
                              position_to_pose_stamped(p[a], tube.frame_id, stamp))
                    bag.write(f"/{name}/cmd_vel", stamp_ns, velocity_to_twist(v[a]))
                arrived |= tube.locate(p) > tube.n_quads
                if done_at is None and arrived.all():
                    done_at = t
                if done_at is not None and t >= done_at + FINISH_MARGIN:
                    break
                bar.update(record_every)
            if step == steps:
                break
            p = single_integrator_step(p, v, dt)
        bar.close()
    per_agent = np.array(step_times) / max(len(p), 1)
    return write_report(bag_path, out, scenario, compute_time_per_step=compute / max(calls, 1),
                        extra={"controller": law, "dt": dt, "steps": calls,
                               "compute_time_per_agent_step_median": float(np.median(per_agent)),
                               "compute_time_per_agent_step_p95": float(
                                   np.percentile(per_agent, 95)), **stats})


def main(argv=None) -> int:
    """``vtube-batch SCENARIO --out DIR [--duration S] [--dt S] [--controller LAW]``."""
    parser = argparse.ArgumentParser(
        prog="vtube-batch",
        description="Simulate a scenario offline; write DIR/bag (rosbag2, MCAP), "
                    "DIR/summary.json, DIR/snapshots.png and DIR/distances.png.")
    parser.add_argument("scenario", type=Path, help="scenario YAML file")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--duration", type=float, help="simulated time [s] (default: scenario)")
    parser.add_argument("--dt", type=float, help="integration step [s] (default: scenario)")
    parser.add_argument("--controller", choices=CONTROLLERS,
                        help="control law: the paper's modified or panel, or the cbf / orca "
                             "baselines (default: scenario, else modified)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        summary = simulate(scenario, args.out, args.duration, args.dt, args.controller,
                           progress=not args.quiet)
    except (ScenarioError, TubeError, BagError, ValueError) as exc:
        print(f"vtube-batch: error: {exc}", file=sys.stderr)
        return 2
    print(summary_line(summary, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
