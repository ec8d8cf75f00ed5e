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
  model, integrated exactly between events (:class:`RealLoop`, one method per source of
  events). Every step between two deliveries of the motion capture is computed in one
  call per host, each agent at its own instant, and the world played back with its
  commands (:class:`_Deferred`, its events typed): the run of stepping each as it comes,
  to the bit, about twice as fast. Deterministic for a seed. The world can also be worse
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
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vtube_agent.agent_core import AgentCore
from vtube_agent.flight import LAND, Flight
from vtube_agent.hosting import AgentGroup
from vtube_agent.laws import available_laws, law_for
from vtube_agent.parking import Parking
from vtube_analysis.bag import BagError, BagWriter, qos_metadata
from vtube_analysis.metrics import FINISH_MARGIN, REST_END, passed, settled_along
from vtube_analysis.report import summary_line, write_report
from vtube_msgs_py import cdr
from vtube_msgs_py.exit_area import PARK, as_received, resolve_on_arrival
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


@dataclass
class _Pending:
    """An agent step taken at ``t`` by agents ``due``; its velocities (and compute time
    per agent [s]) once computed."""

    t: float
    due: np.ndarray
    velocities: list | None = None
    spent: float = 0.0


# The world's events between two deliveries, each played back in order (``_Deferred``).
@dataclass(slots=True)
class _Move:
    """The vehicles move for ``dt`` [s] under their commands."""

    dt: float

    def play(self, world: _Deferred) -> bool:
        world.state = world.vehicle.step(world.state, world.commands, self.dt)
        return False


@dataclass(slots=True)
class _Capture:
    """A frame scheduled now gets the true positions."""

    frame: object

    def play(self, world: _Deferred) -> bool:
        world.mocap.fill(self.frame, world.state.position)
        return False


@dataclass(slots=True)
class _Apply:
    """The vehicles ``up`` (a mask of ``step.due``) act on a step's commands from now."""

    step: _Pending
    up: np.ndarray

    def play(self, world: _Deferred) -> bool:
        step = self.step
        world.commands[step.due[self.up]] = np.asarray(step.velocities)[self.up]
        world.run.step_times.extend([step.spent] * len(step.due))
        return False


@dataclass(slots=True)
class _Expire:
    """The vehicles ``which`` stop: their commands are too old (their failsafe)."""

    which: np.ndarray

    def play(self, world: _Deferred) -> bool:
        world.commands[self.which] = 0.0
        return False


@dataclass(slots=True)
class _Record:
    """A recording instant ``t`` [s]; whether the run is over."""

    t: float

    def play(self, world: _Deferred) -> bool:
        world.rec.write(self.t, world.state.position, world.commands)
        return world.run.record(self.t, world.state.position, world.state.velocity)


class _Deferred:
    """The real loop's world between two pose deliveries, played back once the commands
    of the agents stepped in between are known.

    An agent steps on what has been delivered to it, so all the steps between two
    deliveries can be computed in one call (``AgentGroup.step`` for each process, each agent
    at its own instant) when the next delivery is due. Until then the world's events (the
    vehicles' moves, captures, the commands as each step sets them, records) are queued
    in order, then played back: the run is the one of stepping each agent as it comes, to
    the bit (``test/test_batch.py``, with ``batched`` False)."""

    def __init__(self, hosts: list[AgentGroup], host: np.ndarray, vehicle, mocap,
                 state: VehicleState, commands: np.ndarray, rec: Recording, run: _Run,
                 batched: bool = True):
        self.hosts, self.host, self.vehicle, self.mocap = hosts, host, vehicle, mocap
        # Each agent's index among its host's.
        self.local = np.zeros(len(host), np.int64)
        for h in range(len(hosts)):
            self.local[host == h] = np.arange(int((host == h).sum()))
        self.state, self.commands, self.rec, self.run = state, commands, rec, run
        self.batched = batched
        self.events: list = []
        self.waiting: list[_Pending] = []  # not computed yet (their _Apply events hold them)
        self.waits = np.zeros(len(commands), bool)  # agents among them

    def move(self, dt: float) -> None:
        self.events.append(_Move(dt))

    def capture(self, frame) -> None:
        """A frame scheduled now: it gets the true positions when played back."""
        self.events.append(_Capture(frame))

    def record(self, t: float) -> None:
        self.events.append(_Record(t))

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
        self.events.append(_Apply(step, up))

    def expire(self, which: np.ndarray) -> None:
        """The vehicles ``which`` stop from now on: their commands are too old (their
        failsafe)."""
        self.events.append(_Expire(which))

    def compute(self) -> None:
        """Every waiting step, in one call."""
        if not self.waiting:
            return
        which = np.concatenate([step.due for step in self.waiting])
        times = np.concatenate([np.full(len(step.due), step.t) for step in self.waiting])
        begin = time.perf_counter()
        # One call a host: the law and the guard run once per host, as the agent processes
        # run them (each host's agents in the order they were stepped).
        results: list = [None] * len(which)
        hosts = self.host[which]
        for h in np.unique(hosts):
            rows = np.flatnonzero(hosts == h)
            for row, result in zip(rows, self.hosts[h].step(times[rows],
                                                            self.local[which[rows]]),
                                   strict=True):
                results[row] = result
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
        over = any(event.play(self) for event in self.events)  # stops at the first True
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


class RealLoop:
    """A real loop's run (see the module text): every agent its own AgentCore, fed by the
    motion capture model, at its own rate, hosted per process; vehicles integrated exactly
    between events. Every instant is an integer number of nanoseconds, as on the sim clock
    (``vtube_sim.lockstep``, which flies this loop live). :meth:`fly` takes each instant's
    events source by source, in this order: the vehicles move to it, a frame is captured,
    frames are delivered, links are cut, commands expire, commands start to act, agents
    step, a record is written.

    Args:
        scenario: The scenario (its ``law`` and ``controller`` are the run's law's).
        loop: The loop.
        law: The run's law (its settings go to every agent as they are).
        rec: The recording.
        run: The run's book-keeping.
    """

    #: Compute the steps between two deliveries in one call per host (False: each as it
    #: comes: the same run, slower; ``test/test_batch.py`` flies both).
    batched = True

    def __init__(self, scenario: Scenario, loop: LoopSettings, law, rec: Recording,
                 run: _Run):
        self.scenario, self.loop, self.run = scenario, loop, run
        m = self.m = scenario.n_agents
        # One control phase per process: agents a // agents_per_process share one.
        drawn = self.drawn = draw_schedule(loop, m)
        self.host = drawn.host
        rate = loop.control_rate or 1.0 / loop.dt
        self.frame_period = 1.0 / loop.mocap_rate if loop.mocap_rate else loop.dt
        self.mocap = make_mocap(loop, drawn.mocap)
        self.cores = [AgentCore.of_scenario(scenario, i, 1.0 / rate, law) for i in range(m)]
        # The tube as the agents receive it over ROS (single-precision vertices).
        tube, exit_area = as_received(scenario.tube, scenario.exit_area,
                                      scenario.safety_radius, scenario.avoidance_radius)
        # Hosted as the agent processes host them: a tracker of every pose per process,
        # and one law, flight and guard for its agents (built once a process).
        self.hosts = [AgentGroup([self.cores[i] for i in np.flatnonzero(self.host == h)])
                      for h in range(self.host[-1] + 1)]
        for core in self.cores:
            core.set_tube(tube, exit_area)
        self.frame_id = scenario.tube.frame_id
        self.links = Links.of(scenario)
        self.world = _Deferred(self.hosts, self.host, make_vehicle(loop), self.mocap,
                               VehicleState.at_rest(scenario.positions), np.zeros((m, 2)),
                               rec, run, self.batched)
        # A process ticks at its grid's instants; each agent from its first after its start.
        self.grids = [Grid.of(rate, p) for p in drawn.phase]
        self.start = np.array([ns(x) for x in drawn.start], dtype=np.int64)
        self.next_tick = np.array([g.first_from(t) for g, t in
                                   zip(self.grids, self.start, strict=True)], dtype=np.int64)
        self.stalls = _Stalls(loop.stall_every, loop.stall_length, self.host[-1] + 1,
                              run.duration, drawn.stalls) if loop.stall_every else None
        # The vehicles' failsafe (if any): when each one's command stops acting (NEVER: never).
        self.failsafe = loop.cmd_timeout is not None
        self.timeout = NEVER if loop.cmd_timeout is None else ns(loop.cmd_timeout)
        self.expires = np.full(m, NEVER, dtype=np.int64)
        # Without a failsafe a vehicle whose link goes down stops at once.
        self.cuts = deque([] if self.failsafe else self.links.starts_ns())
        self.duration = ns(run.duration)
        self.latency = ns(loop.command_latency)
        self.frames = self.records = 0
        # Steps whose commands the vehicles act on only command_latency later: (when, step)
        # (a burst on the link: later, and every command after it too, so always in order).
        self.acting: deque[tuple[int, _Pending]] = deque()
        self.link_free = 0
        self.delayed = bool(loop.command_latency or loop.link_burst_share)
        self.t = 0  # now [ns]

    def fly(self) -> int:
        """The run, to its end; returns the number of agent steps."""
        world = self.world
        while True:
            self._advance()
            self._capture()
            delivered = deliver_ns(self.mocap, self.t)
            if delivered and world.play():
                break
            self._deliver(delivered)
            self._cut_links()
            self._expire()
            self._act()
            self._tick()
            if self._record():
                break
        return len(self.run.step_times)

    def _advance(self) -> None:
        """To the next instant anything happens at; the vehicles move there."""
        t_next = min(ns(self.frames * self.frame_period), ns(self.records / RECORD_RATE),
                     int(self.next_tick.min()), arrival_ns(self.mocap), self.duration,
                     self.acting[0][0] if self.acting else NEVER, int(self.expires.min()),
                     self.cuts[0][0] if self.cuts else NEVER)
        if t_next > self.t:
            self.world.move((t_next - self.t) * 1e-9)
            self.t = t_next

    def _capture(self) -> None:
        """A motion capture frame, if one is due."""
        if ns(self.frames * self.frame_period) <= self.t:
            self.world.capture(self.mocap.schedule(self.t * 1e-9, self.m))
            self.frames += 1

    def _deliver(self, delivered) -> None:
        """Frames that arrive now: each agent started its own pose, each host the frame."""
        t, now = self.t, self.t * 1e-9
        for frame in delivered:
            age = (t - ns(frame.stamp)) * 1e-9
            seen = frame.positions[frame.visible]
            for i in np.flatnonzero(frame.visible & (self.start <= t)):
                self.cores[i].on_own_pose(frame.positions[i], 0.0, self.frame_id, age, now)
            for group in self.hosts:
                group.on_pose_frame(seen, self.frame_id, age, now)

    def _cut_links(self) -> None:
        """Links that go down now (without a failsafe: the vehicle stops at once)."""
        while self.cuts and self.cuts[0][0] <= self.t:
            self.world.expire(np.array([self.cuts.popleft()[1]]))

    def _expire(self) -> None:
        """Commands older than the vehicles' failsafe stop them."""
        if self.failsafe and (gone := self.expires <= self.t).any():
            self.world.expire(np.flatnonzero(gone))
            self.expires[gone] = NEVER

    def _act(self) -> None:
        """Steps whose commands reach their vehicles now (over links that are up)."""
        while self.acting and self.acting[0][0] <= self.t:
            step = self.acting.popleft()[1]
            up = self.links.up(step.due, self.t * 1e-9)
            self.world.apply(step, up)
            self.expires[step.due[up]] = self.t + self.timeout

    def _tick(self) -> None:
        """The agents due step (not those of a stalled process); their commands act now,
        or ``command_latency`` (and a burst) later."""
        t, loop = self.t, self.loop
        due = np.flatnonzero(self.next_tick <= t)
        if self.stalls is not None and len(due):
            # A stalled process steps none of its agents until the stall is over.
            ends = self.stalls.end(self.host[due], t)
            stalled = ends > t
            for i, end in zip(due[stalled], ends[stalled], strict=True):
                self.next_tick[i] = self.grids[i].first_from(int(end))
            due = due[~stalled]
        if not len(due):
            return
        now = t * 1e-9
        up = None if self.delayed else self.links.up(due, now)
        step = self.world.step(now, due, up)
        if self.delayed:
            at = t + self.latency
            bursts = self.drawn.bursts
            if loop.link_burst_share and bursts.random() < loop.link_burst_share:
                at += ns(bursts.uniform(0.0, loop.link_burst))
            # One link, in order: what follows a late command arrives after it.
            self.link_free = max(at, self.link_free)
            self.acting.append((self.link_free, step))
        else:
            self.expires[due[up]] = t + self.timeout
        for i in due:
            self.next_tick[i] = self.grids[i].first_from(t + 1)

    def _record(self) -> bool:
        """A record, if one is due; whether the run has reached its duration."""
        if ns(self.records / RECORD_RATE) > self.t:
            return False
        self.world.record(self.t * 1e-9)
        self.records += 1
        if self.t >= self.duration:
            self.world.play()
            return True
        return False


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
