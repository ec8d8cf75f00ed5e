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
  model, integrated exactly between events. Every step between two deliveries of the
  motion capture is computed in one call, each agent at its own instant, and the world
  played back with its commands (:class:`_Deferred`): the run of stepping each as it comes,
  to the bit, about twice as fast. Deterministic for a seed. The world can also be worse
  than the agents are told: processes that stall (``stall_every``), a link that is late
  now and then (``link_burst_share``), vehicles that stop on a stale command
  (``cmd_timeout``, their failsafe), and the scenario's ``faults``: links that go down in
  flight (``vtube_sim.faults``).

A run ends ``FINISH_MARGIN`` after every agent has arrived, is dead (a fault took its link
for good) or has made less than ``r_s`` of progress in ``REST_END`` (held up for good), or
at ``duration``; the
summary's ``never_arrived`` says who did not arrive and why.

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
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vtube_agent.agent_core import AgentCore, step_cores
from vtube_agent.flight import LAND, Flight
from vtube_agent.hosting import AgentGroup
from vtube_agent.laws import available_laws, law_for
from vtube_agent.parking import Parking
from vtube_analysis.bag import BagError, BagWriter, qos_metadata
from vtube_analysis.metrics import FINISH_MARGIN, REST_END, passed, settled_along
from vtube_analysis.report import summary_line, write_report
from vtube_msgs_py import cdr
from vtube_msgs_py.exit_area import as_received
from vtube_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from vtube_msgs_py.schedule import NEVER, Grid, draw_schedule, ns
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
from vtube_sim.mocap import arrival_ns, deliver_ns, make_mocap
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
        self.done_at = None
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


@dataclass
class _Pending:
    """An agent step taken at ``t`` by agents ``due``; its velocities (and compute time
    per agent [s]) once computed."""

    t: float
    due: np.ndarray
    velocities: list | None = None
    spent: float = 0.0


class _Deferred:
    """The real loop's world between two pose deliveries, played back once the commands
    of the agents stepped in between are known.

    An agent steps on what has been delivered to it, so all the steps between two
    deliveries can be computed in one call (``step_cores``, each agent at its own instant,
    the law and guard once per process) when the next delivery is due. Until then the
    world's events (the vehicles' moves, captures, the commands as each step sets them,
    records) are queued in order,
    then played back: the run is the one of stepping each agent as it comes, to the bit
    (``test/test_batch.py``)."""

    MOVE, CAPTURE, APPLY, RECORD, EXPIRE = range(5)

    def __init__(self, cores: list[AgentCore], vehicle, mocap, state: VehicleState,
                 commands: np.ndarray, rec: Recording, run: _Run, batched: bool = True):
        self.cores, self.vehicle, self.mocap = cores, vehicle, mocap
        self.state, self.commands, self.rec, self.run = state, commands, rec, run
        self.batched = batched
        self.events: list[tuple] = []
        self.waiting: list[_Pending] = []  # not computed yet (their APPLY events hold them)
        self.waits = np.zeros(len(commands), bool)  # agents among them

    def move(self, dt: float) -> None:
        self.events.append((self.MOVE, dt))

    def capture(self, frame) -> None:
        """A frame scheduled now: it gets the true positions when played back."""
        self.events.append((self.CAPTURE, frame))

    def record(self, t: float) -> None:
        self.events.append((self.RECORD, t))

    def step(self, t: float, due: np.ndarray, up: np.ndarray | None = None) -> _Pending:
        """Agents ``due`` step at ``t``: computed with the others before the next delivery
        (at once if one of them still waits: its step needs its last command). The
        vehicles ``up`` (a mask of ``due``) act on it now; none (None) until :meth:`apply`
        says so."""
        if self.waits[due].any():
            self.compute()
        step = _Pending(t, due)
        if up is not None:
            self.apply(step, up)
        self.waiting.append(step)
        self.waits[due] = True
        if not self.batched:
            self.compute()
        return step

    def apply(self, step: _Pending, up: np.ndarray) -> None:
        """The vehicles ``up`` (a mask of ``step.due``: those whose link is up) act on a
        step's commands from now on."""
        self.events.append((self.APPLY, (step, up)))

    def expire(self, which: np.ndarray) -> None:
        """The vehicles ``which`` stop from now on: their commands are too old (their
        failsafe)."""
        self.events.append((self.EXPIRE, which))

    def compute(self) -> None:
        """Every waiting step, in one call."""
        if not self.waiting:
            return
        which = np.concatenate([step.due for step in self.waiting])
        times = np.concatenate([np.full(len(step.due), step.t) for step in self.waiting])
        begin = time.perf_counter()
        # One call: the law and the guard run once per host (step_cores batches by
        # tracker, and each host has its own), as the agent processes run them.
        results = step_cores([self.cores[k] for k in which], times)
        spent = (time.perf_counter() - begin) / len(which)
        k = 0
        for step in self.waiting:
            step.velocities = [r.velocity for r in results[k:k + len(step.due)]]
            step.spent = spent
            k += len(step.due)
        self.waiting.clear()
        self.waits[:] = False

    def play(self) -> bool:
        """Compute what waits and play the world back; whether every agent is done (then
        the events after that record are dropped; the loop stops at ``duration``)."""
        self.compute()
        over = False
        for kind, value in self.events:
            if kind == self.MOVE:
                self.state = self.vehicle.step(self.state, self.commands, value)
            elif kind == self.CAPTURE:
                self.mocap.fill(value, self.state.position)
            elif kind == self.APPLY:
                step, up = value
                self.commands[step.due[up]] = np.asarray(step.velocities)[up]
                self.run.step_times.extend([step.spent] * len(step.due))
            elif kind == self.EXPIRE:
                self.commands[value] = 0.0
            else:
                self.rec.write(value, self.state.position, self.commands)
                if self.run.record(value, self.state.position, self.state.velocity):
                    over = True
                    break
        self.events.clear()
        return over


class _Stalls:
    """When each process stalls: stalls of ``length`` [s] start as a Poisson process with a
    mean gap of ``every`` [s], one at a time; kept in integer nanoseconds."""

    def __init__(self, every: float, length: float, processes: int, duration: float, rng):
        self.starts, self.ends = [], []
        for _ in range(processes):
            starts, t = [], 0.0
            while (t := t + rng.exponential(every)) < duration:
                starts.append(t)
                t += length
            self.starts.append(np.array([ns(x) for x in starts], dtype=np.int64))
            self.ends.append(np.array([ns(x + length) for x in starts], dtype=np.int64))

    def end(self, hosts: np.ndarray, t_ns: int) -> np.ndarray:
        """When the stall of each process in ``hosts`` that holds at ``t_ns`` ends [ns], or
        -1 for a process not stalled then."""
        out = np.full(len(hosts), -1, dtype=np.int64)
        for k, h in enumerate(hosts):
            i = int(np.searchsorted(self.starts[h], t_ns, side="right")) - 1
            if i >= 0 and t_ns < self.ends[h][i]:
                out[k] = self.ends[h][i]
        return out


def _real(scenario: Scenario, loop: LoopSettings, rec: Recording, run: _Run,
          batched: bool = True) -> int:
    """Every agent its own AgentCore, fed by the motion capture model, at its own rate;
    vehicles integrated exactly between events; the steps between two deliveries computed
    in one call (``batched``; else each as it comes, the same run). Every instant is an
    integer number of nanoseconds, as on the sim clock (``vtube_sim.lockstep``, which flies
    this loop live). Returns the number of agent steps."""
    m = scenario.n_agents
    # One control phase per process: agents a // agents_per_process share one.
    drawn = draw_schedule(loop, m)
    host = drawn.host
    rate = loop.control_rate or 1.0 / loop.dt
    frame_period = 1.0 / loop.mocap_rate if loop.mocap_rate else loop.dt
    mocap = make_mocap(loop, drawn.mocap)
    period = 1.0 / rate
    cores = [AgentCore(name, float(vm), scenario.safety_radius, scenario.avoidance_radius,
                       scenario.agent, scenario.law, scenario.controller, period)
             for name, vm in zip(scenario.names, scenario.max_speeds, strict=True)]
    # The tube as the agents receive it over ROS (single-precision vertices).
    tube, exit_area = as_received(scenario.tube, scenario.exit_area, scenario.safety_radius,
                                  scenario.avoidance_radius)
    # Hosted as the agent processes host them: a tracker of every pose per process, and
    # one law, flight and guard for its agents (built once a process).
    hosts = [AgentGroup([cores[i] for i in np.flatnonzero(host == h)])
             for h in range(host[-1] + 1)]
    for core in cores:
        core.set_tube(tube, exit_area)
    frame_id = scenario.tube.frame_id
    links = Links.of(scenario)
    world = _Deferred(cores, make_vehicle(loop), mocap,
                      VehicleState.at_rest(scenario.positions), np.zeros((m, 2)), rec, run,
                      batched)
    # A process ticks at its grid's instants; each agent from its first after its start.
    grids = [Grid.of(rate, p) for p in drawn.phase]
    start = np.array([ns(x) for x in drawn.start], dtype=np.int64)
    next_tick = np.array([g.first_from(t) for g, t in zip(grids, start, strict=True)],
                         dtype=np.int64)
    stalls = _Stalls(loop.stall_every, loop.stall_length, host[-1] + 1, run.duration,
                     drawn.stalls) if loop.stall_every else None
    # The vehicles' failsafe (if any): when each one's command stops acting (NEVER: never).
    failsafe = loop.cmd_timeout is not None
    timeout = ns(loop.cmd_timeout) if failsafe else NEVER
    expires = np.full(m, NEVER, dtype=np.int64)
    # Without a failsafe a vehicle whose link goes down stops at once.
    cuts = deque([] if failsafe else links.starts_ns())
    duration = ns(run.duration)
    latency = ns(loop.command_latency)
    frames = records = 0
    # Steps whose commands the vehicles act on only command_latency later: (when, step).
    # (a burst on the link: later, and every command after it too, so always in order).
    acting: deque[tuple[int, _Pending]] = deque()
    link_free = 0
    delayed = bool(loop.command_latency or loop.link_burst_share)
    t = 0
    while True:
        t_next = min(ns(frames * frame_period), ns(records / RECORD_RATE),
                     int(next_tick.min()), arrival_ns(mocap), duration,
                     acting[0][0] if acting else NEVER, int(expires.min()),
                     cuts[0][0] if cuts else NEVER)
        if t_next > t:
            world.move((t_next - t) * 1e-9)
            t = t_next
        now = t * 1e-9
        if ns(frames * frame_period) <= t:
            world.capture(mocap.schedule(now, m))
            frames += 1
        delivered = deliver_ns(mocap, t)
        if delivered and world.play():
            break
        for frame in delivered:
            age = (t - ns(frame.stamp)) * 1e-9
            seen = frame.positions[frame.visible]
            for i in np.flatnonzero(frame.visible & (start <= t)):
                cores[i].on_own_pose(frame.positions[i], 0.0, frame_id, age, now)
            for group in hosts:
                group.on_pose_frame(seen, frame_id, age, now)
        while cuts and cuts[0][0] <= t:
            world.expire(np.array([cuts.popleft()[1]]))
        if failsafe and (gone := expires <= t).any():
            world.expire(np.flatnonzero(gone))
            expires[gone] = NEVER
        while acting and acting[0][0] <= t:
            step = acting.popleft()[1]
            up = links.up(step.due, now)
            world.apply(step, up)
            expires[step.due[up]] = t + timeout
        due = np.flatnonzero(next_tick <= t)
        if stalls is not None and len(due):
            # A stalled process steps none of its agents until the stall is over.
            ends = stalls.end(host[due], t)
            stalled = ends > t
            for i, end in zip(due[stalled], ends[stalled], strict=True):
                next_tick[i] = grids[i].first_from(int(end))
            due = due[~stalled]
        if len(due):
            up = None if delayed else links.up(due, now)
            step = world.step(now, due, up)
            if delayed:
                at = t + latency
                if loop.link_burst_share and drawn.bursts.random() < loop.link_burst_share:
                    at += ns(drawn.bursts.uniform(0.0, loop.link_burst))
                # One link, in order: what follows a late command arrives after it.
                link_free = max(at, link_free)
                acting.append((link_free, step))
            else:
                expires[due[up]] = t + timeout
            for i in due:
                next_tick[i] = grids[i].first_from(t + 1)
        if ns(records / RECORD_RATE) <= t:
            world.record(now)
            records += 1
            if t >= duration:
                world.play()
                break
    return len(run.step_times)


def simulate(scenario: Scenario, out: Path, duration: float | None = None,
             dt: float | None = None, law: str | None = None, progress: bool = True,
             loop: LoopSettings | None = None, batched: bool = True,
             figures: bool = True) -> dict:
    """Run the scenario, write ``out/bag`` and the report; return the summary.

    Args:
        scenario: The scenario.
        out: Output directory (``out/bag`` must not exist).
        duration: Longest simulated time [s] (default: the scenario's).
        dt: Integration step [s] (default: the scenario's).
        law: Control law name (default: the scenario's).
        progress: Show a progress bar.
        loop: The loop to simulate (default: the scenario's ``sim`` section).
        batched: A real loop computes the agents' steps between two deliveries in one
            call (False: each as it comes; the same run, slower).
        figures: Draw the report's figures (``out/snapshots.png``, ``out/distances.png``).

    Raises:
        ValueError: bad parameters or a tube the controller cannot use.
        BagError: ``out/bag`` exists.
    """
    loop = loop or scenario.sim
    changes = {k: v for k, v in (("duration", duration), ("dt", dt)) if v is not None}
    for name, value in changes.items():
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"--{name}: must be finite and > 0, got {value}")
    loop = replace(loop, **changes)
    built = law_for(scenario, law)
    flight = Flight(built, scenario.exit_area, scenario.agent.on_arrival)
    # The agents of the real loop build the same law from the scenario.
    scenario = replace(scenario, law=built.name, sim=loop,
                       controller=built.settings.changed())
    out.mkdir(parents=True, exist_ok=True)
    bag_path = out / "bag"
    epoch_ns = int(time.time()) * 1_000_000_000
    run = _Run(scenario, loop.duration, progress, flight.parking)
    with BagWriter(bag_path) as bag:
        rec = Recording(bag, scenario, epoch_ns)
        steps = _ideal(scenario, flight, loop, rec, run) if loop.ideal else \
            _real(scenario, loop, rec, run, batched)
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
