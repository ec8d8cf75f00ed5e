"""Offline batch simulator (``vtube-batch``): vehicles (``vtube_sim.vehicle``) driven by a
control law (``vtube_agent.laws``) through the loop of the scenario's ``sim`` section,
recorded to a rosbag2 and reported with the same code as ``vtube-report``.

Room: simulation and I/O; the maths is in ``vtube_agent``, the metrics in
``vtube_analysis``. Two ways to run, chosen by the loop:

* **The ideal loop** (the ``sim`` defaults: the paper's setting): every integration step,
  all commands at once from exact positions (``Flight.commands`` on the whole swarm: the
  law, then parking past the finishing line), forward Euler, as the paper's MATLAB does:
  the law alone.
* **A real loop** (any of ``control_rate``, ``mocap_rate``, ``latency``, ``noise_std``,
  ``dropout``, ``response_time``, ``start_spread`` set): every agent is its own
  :class:`~vtube_agent.agent_core.AgentCore`, the same class as in the agent node, hosted
  as the agent nodes host them (``vtube_agent.hosting``: one tracker of the motion capture
  model's frames per process, its agents due stepped in one call), stepping at the
  control rate with a random phase per process (``agents_per_process`` agents share one),
  holding its command in between; vehicles follow their commands through the vehicle
  model, integrated exactly between events (``vtube_sim.real_loop.RealLoop``, one method
  per source of events). Every step between two deliveries of the motion capture is
  computed in one call per host, each agent at its own instant, and the world played back
  with its commands: the run of stepping each as it comes, to the bit, about twice as
  fast. Deterministic for a seed. The world can also be worse
  than the agents are told: processes that stall (``stall_every``), a link that is late
  now and then (``link_burst_share``), vehicles that stop on a stale command
  (``cmd_timeout``, their failsafe), and the scenario's ``faults``: links that go down in
  flight (``vtube_sim.faults``).

A run ends ``FINISH_MARGIN`` after every agent has arrived, is dead (a fault took its link
for good) or has made less than ``r_s`` of progress in ``REST_END`` (held up for good), or
at ``duration``; the summary's ``never_arrived`` says who did not arrive and why.

Bags hold ``/vtube/tube``, go at time 0 (``/vtube/go_time``) and, at 100 Hz, the ground
truth (``/vtube/ground_truth`` with ``/vtube/agent_names``, as a live bag), every agent's
true position (``/<name>/pose``) and command (``/<name>/cmd_vel``), stamped with the run's
start (wall clock, whole seconds) plus simulated time.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vtube_agent.flight import LAND, Flight
from vtube_agent.laws import available_laws, law_for
from vtube_agent.parking import Parking
from vtube_analysis.bag import BagError, BagWriter, qos_metadata
from vtube_analysis.metrics import FINISH_MARGIN, REST_END, passed, settled_along
from vtube_analysis.report import summary_line, write_report
from vtube_msgs_py import cdr
from vtube_msgs_py.exit_area import PARK, resolve_on_arrival
from vtube_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from vtube_msgs_py.settings import LoopSettings
from vtube_msgs_py.topics import (
    AGENT_NAMES_TOPIC,
    EXIT_SLOTS_TOPIC,
    EXIT_TOPIC,
    GO_TIME_TOPIC,
    GROUND_TRUTH_TOPIC,
    TUBE_TOPIC,
    cmd_topic,
    pose_topic,
)
from vtube_msgs_py.tube import TubeError
from vtube_sim.faults import Links
from vtube_sim.lockstep import RECORD_RATE
from vtube_sim.real_loop import RealLoop
from vtube_sim.vehicle import VehicleState, make_vehicle

#: Events closer than this are simultaneous [s].
EPSILON = 1e-9


class Recording:
    """The bag of a batch run: the tube, go (at time 0, ``/vtube/go_time``), and at 100 Hz
    the ground truth (``/vtube/ground_truth`` in the order of ``/vtube/agent_names``, as a
    live bag has it), each agent's true pose and its command."""

    def __init__(self, bag: BagWriter, scenario: Scenario, epoch_ns: int):
        self.bag, self.scenario, self.epoch_ns = bag, scenario, epoch_ns
        tube = scenario.tube
        bag.add_topic(TUBE_TOPIC, "geometry_msgs/msg/PolygonStamped", qos_metadata(latched=True))
        bag.add_topic(AGENT_NAMES_TOPIC, "std_msgs/msg/String", qos_metadata(latched=True))
        bag.add_topic(GO_TIME_TOPIC, "rosgraph_msgs/msg/Clock", qos_metadata(latched=True))
        bag.add_topic(GROUND_TRUTH_TOPIC, "geometry_msgs/msg/PoseArray",
                      qos_metadata(latched=False, reliable=False, depth=5))
        bag.write_raw(AGENT_NAMES_TOPIC, epoch_ns, cdr.encode_string(",".join(scenario.names)))
        bag.write_raw(GO_TIME_TOPIC, epoch_ns, cdr.encode_clock(epoch_ns))
        for name in scenario.names:
            bag.add_topic(pose_topic(name), "geometry_msgs/msg/PoseStamped",
                          qos_metadata(latched=False, reliable=False, depth=5))
            bag.add_topic(cmd_topic(name), "geometry_msgs/msg/Twist")
        sec, nanosec = divmod(epoch_ns, 1_000_000_000)
        bag.write_raw(TUBE_TOPIC, epoch_ns, cdr.encode_polygon_stamped(
            sec, nanosec, tube.frame_id, tube.outline()))
        if scenario.exit_area is not None:
            bag.add_topic(EXIT_TOPIC, "geometry_msgs/msg/PolygonStamped",
                          qos_metadata(latched=True))
            bag.add_topic(EXIT_SLOTS_TOPIC, "geometry_msgs/msg/PoseArray",
                          qos_metadata(latched=True))
            bag.write_raw(EXIT_TOPIC, epoch_ns, cdr.encode_polygon_stamped(
                sec, nanosec, tube.frame_id, scenario.exit_area.polygon))
            bag.write_raw(EXIT_SLOTS_TOPIC, epoch_ns, cdr.encode_pose_array(
                sec, nanosec, tube.frame_id, scenario.exit_area.slots))

    def write(self, t: float, positions: np.ndarray, commands: np.ndarray) -> None:
        stamp_ns = self.epoch_ns + int(round(t * 1e9))
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        frame = self.scenario.tube.frame_id
        self.bag.write_raw(GROUND_TRUTH_TOPIC, stamp_ns,
                           cdr.encode_pose_array(sec, nanosec, frame, positions))
        for a, name in enumerate(self.scenario.names):
            self.bag.write_raw(pose_topic(name), stamp_ns, cdr.encode_pose_stamped(
                sec, nanosec, frame, positions[a, 0], positions[a, 1]))
            self.bag.write_raw(cmd_topic(name), stamp_ns,
                               cdr.encode_twist(commands[a, 0], commands[a, 1]))


class _Run:
    """Book-keeping shared by both loops: arrival, the stop rule, the progress bar and the
    controller's compute time.

    An agent is done once it has passed the finishing line (``fly_on``) or, where agents
    park, once it is parked: within ``PARK_TOLERANCE r_s`` of its slot and at rest; or once
    it is dead (a fault took its link for good); or once it has made less than ``r_s`` of
    progress along the tube in ``REST_END`` (held up for good). The run stops
    ``FINISH_MARGIN`` after every agent is done, or at ``duration``."""

    def __init__(self, scenario: Scenario, duration: float, progress: bool,
                 parking: Parking | None = None):
        self.scenario, self.duration, self.parking = scenario, duration, parking
        self.arrived = np.zeros(scenario.n_agents, bool)
        self.links = Links.of(scenario)
        # (t, positions, progress) over the last REST_END
        self.track: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self.done_at: float | None = None
        self.step_times: list[float] = []
        self.bar = tqdm(total=int(math.ceil(duration)), unit="s", disable=not progress or None,
                        file=sys.stderr, mininterval=0.5, desc="vtube-batch")
        self.shown = 0

    def parked(self, positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """Which agents are parked (all False without parking)."""
        if self.parking is None:
            return np.zeros(len(positions), bool)
        slot = self.parking.targets(positions, self.parking.past_finish(positions)
                                    | self.arrived)
        return self.parking.parked(positions, velocities, slot)

    def record(self, t: float, positions: np.ndarray, velocities: np.ndarray) -> bool:
        """Update arrival at a recording instant; whether the run is over."""
        self.arrived |= passed(self.scenario.tube, positions)
        done = self.arrived if self.parking is None else self.parked(positions, velocities)
        # Each record's progress along the tube once, not again at every later record.
        tube = self.scenario.tube
        self.track.append((t, positions.copy(), tube.progress(positions)))
        while self.track[0][0] < t - REST_END - EPSILON:
            self.track.popleft()
        if self.track[0][0] <= t - REST_END + EPSILON:
            done = done | settled_along(np.array([g for *_, g in self.track]),
                                        np.array([p for _, p, _ in self.track]),
                                        self.scenario.safety_radius,
                                        float(tube.centreline_cumulative[-1]))
        done = done | self.links.dead(t)
        if self.done_at is None and done.all():
            self.done_at = t
        if int(t) > self.shown:
            self.bar.update(int(t) - self.shown)
            self.shown = int(t)
        return self.done_at is not None and t >= self.done_at + FINISH_MARGIN - EPSILON


def _ideal(scenario: Scenario, flight: Flight, loop: LoopSettings, rec: Recording,
           run: _Run) -> int:
    """Every step: all commands from exact positions, forward Euler: the paper's law alone,
    as in the paper (the guard, for held commands, has nothing to do at a 1 ms step), then
    parking past the finishing line where the scenario has an exit area. A landing agent
    stops once parked and stays where it is. Returns the step count."""
    dt = loop.dt
    vehicle = make_vehicle(loop)
    speeds = scenario.max_speeds
    record_every = max(1, int(round(1.0 / (RECORD_RATE * dt))))
    steps = int(np.ceil(run.duration / dt - 1e-9))
    state = VehicleState.at_rest(scenario.positions)
    v = np.zeros_like(state.position)
    landed = np.zeros(scenario.n_agents, bool)
    links = Links.of(scenario)
    every = np.arange(scenario.n_agents)
    flight.commands(state.position, speeds, arrived=run.arrived, velocities=v, dt=dt)  # compile
    for step in range(steps + 1):
        t = step * dt
        begin = time.perf_counter()
        v = flight.commands(state.position, speeds, arrived=run.arrived, velocities=v,
                            dt=dt).velocity
        v[landed] = 0.0
        if links.faults:
            # A vehicle without commands stops at once (no failsafe delay at a 1 ms step).
            v[~links.up(every, t)] = 0.0
        run.step_times.append((time.perf_counter() - begin) / scenario.n_agents)
        if step % record_every == 0 or step == steps:
            rec.write(t, state.position, v)
            if run.record(t, state.position, v):
                break
            if flight.on_arrival == LAND:
                landed |= run.parked(state.position, v)
        if step == steps:
            break
        state = vehicle.step(state, v, dt)
    return len(run.step_times)


def simulate(scenario: Scenario, out: Path, duration: float | None = None,
             dt: float | None = None, law: str | None = None, progress: bool = True,
             loop: LoopSettings | None = None, figures: bool = True) -> dict:
    """Run the scenario, write ``out/bag`` and the report; return the summary.

    Args:
        scenario: The scenario.
        out: Output directory (``out/bag`` must not exist).
        duration: Longest simulated time [s] (default: the scenario's).
        dt: Integration step [s] (default: the scenario's).
        law: Control law name (default: the scenario's).
        progress: Show a progress bar.
        loop: The loop to simulate (default: the scenario's ``sim`` section).
        figures: Draw the report's figures (``out/snapshots.png``, ``out/distances.png``).

    Raises:
        ValueError: bad parameters or a tube the controller cannot use.
        BagError: ``out/bag`` exists.
    """
    loop = loop or scenario.sim
    for name, value in (("duration", duration), ("dt", dt)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise ValueError(f"--{name}: must be finite and > 0, got {value}")
    loop = replace(loop, duration=loop.duration if duration is None else duration,
                   dt=loop.dt if dt is None else dt)
    make_vehicle(loop)  # a vehicle the world cannot build: refused before the bag exists
    built = law_for(scenario, law)
    scenario = replace(scenario, law=built.name, sim=loop)
    # The ideal loop flies one Flight for the swarm; a real loop's agents build their own
    # (one a process), and the run judges parking with the world's Parking.
    flight, parking = None, None
    if loop.ideal:
        flight = Flight(built, scenario.exit_area, scenario.agent.on_arrival)
        parking = flight.parking
    elif scenario.exit_area is not None and resolve_on_arrival(
            scenario.agent.on_arrival, True) in (PARK, LAND):
        parking = Parking.for_law(built, scenario.exit_area)
    out.mkdir(parents=True, exist_ok=True)
    bag_path = out / "bag"
    epoch_ns = int(time.time()) * 1_000_000_000
    run = _Run(scenario, loop.duration, progress, parking)
    with BagWriter(bag_path) as bag:
        rec = Recording(bag, scenario, epoch_ns)
        steps = _ideal(scenario, flight, loop, rec, run) if flight is not None else \
            RealLoop(scenario, loop, built, rec, run).fly()
    run.bar.close()
    per_agent = np.array(run.step_times)
    extra = {"controller": scenario.law, "dt": loop.dt, "steps": steps,
             "loop": loop.changed(), "agents_told": scenario.agent.changed(),
             "compute_time_per_agent_step_median": float(np.median(per_agent)),
             "compute_time_per_agent_step_p95": float(np.percentile(per_agent, 95)),
             **getattr(built, "stats", {})}
    return write_report(bag_path, out, scenario, extra=extra,
                        compute_time_per_step=float(per_agent.mean() * scenario.n_agents)
                        if loop.ideal else None, figures=figures,
                        dead=run.links.what(scenario.names))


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
    parser.add_argument("--controller", metavar="LAW",
                        help=f"control law, one of {', '.join(available_laws())} "
                             f"(default: the scenario's, else modified)")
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
