"""The batch simulator's real loop (``vtube-batch`` on any loop but the ideal one): every
agent its own :class:`~vtube_agent.agent_core.AgentCore`, hosted per process
(``vtube_agent.hosting``), fed by the motion capture model; vehicles integrated exactly
between events.

Room: simulation, the world's side. :class:`RealLoop` takes each instant's events source
by source (one method each); :class:`_Deferred` holds the world between two pose
deliveries and plays it back, its events typed, once the commands of every agent stepped
in between are computed in one call per host: the run of stepping each as it comes, to
the bit (``test/test_batch.py``). Every instant is an integer number of nanoseconds, as on
the sim clock (``vtube_sim.lockstep``, which flies this loop live). The recording and the
stop rule are ``vtube_sim.batch``'s (``Recording``, ``_Run``).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vtube_agent.agent_core import AgentCore
from vtube_agent.hosting import AgentGroup
from vtube_msgs_py.exit_area import as_received
from vtube_msgs_py.scenario import Scenario
from vtube_msgs_py.schedule import NEVER, Grid, draw_schedule, ns
from vtube_msgs_py.settings import LoopSettings
from vtube_sim.faults import Links
from vtube_sim.lockstep import RECORD_RATE
from vtube_sim.mocap import arrival_ns, deliver_ns, make_mocap
from vtube_sim.vehicle import VehicleState, make_vehicle

if TYPE_CHECKING:
    from vtube_sim.batch import Recording, _Run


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


__all__ = ["RealLoop"]
