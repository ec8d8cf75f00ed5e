"""The simulated world on its own clock, in lockstep with the agents (pure numpy, no ROS).

Room: layer 1 simulation, the **world** of ``vtube-sim --ros-args -p clock:=sim``; the node
(``vtube_sim.sim_node``) only moves its frames, instants and commands over ROS. Time is
integer nanoseconds and only this class advances it, from one instant of the world to the
next: a motion capture frame captured or delivered, an agent's control instant, a command
that starts to act, a failsafe that stops a vehicle.

It keeps two frontiers. **Hand-out** (:attr:`t_ns`, the sim's ``/clock``) is the instant
whose frames and control instants the agents have been given. **Physics**
(:attr:`p_ns`, :attr:`state`) is how far the vehicles have been stepped: never past a
command that starts to act before its agent has answered it. Hand-out goes ahead of
physics as far as every frame it delivers has been captured, so a later instant is handed
out while an earlier one is still being computed wherever no frame the later one delivers
can hold a position the earlier command moved (a frame captured before the earlier
instant plus ``command_latency``); the flight is the same however long the agents take to
compute, and in whatever order they answer.

After go the world is the batch simulator's real loop (``vtube_sim.real_loop``), instant
for instant: go takes effect at the first whole second of simulated time after the sim saw
it (:data:`GO_SYNC`; the sim announces the instant to the agents before its clock reaches
it); from there frames are captured every ``1 / mocap_rate`` with the batch's noise and
dropout draws (``draw_schedule``), each process ticks at its phase plus whole periods, and
a command acts from its instant plus ``command_latency``, in order. Before go the world is
at rest and its frames have draws of their own.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from vtube_msgs_py.schedule import NEVER, Grid, draw_schedule, ns
from vtube_sim.faults import Links
from vtube_sim.mocap import Frame, MocapModel, arrival_ns, deliver_ns, make_mocap
from vtube_sim.vehicle import VehicleState

#: Go takes effect at the first multiple of this after it is seen [ns].
GO_SYNC = 1_000_000_000
#: The batch simulator records its flight at this rate [Hz]; its records are instants of
#: its world (they end a vehicle's move), so they are this world's too after go.
RECORD_RATE = 100.0
#: At most this many instants a :meth:`LockstepWorld.progress`, so that the sim takes the
#: commands that came in between.
MAX_INSTANTS = 64


@dataclass
class Instant:
    """One instant handed out to the agents.

    Attributes:
        t_ns: When [ns].
        frames: The frames that arrive then, oldest first (published before the instant).
        due: The agents whose control instant it is (each must answer it).
    """

    t_ns: int
    frames: list[Frame]
    due: np.ndarray

    @property
    def brings_anything(self) -> bool:
        """Whether the agents need it: it brings frames or asks for commands."""
        return bool(self.frames) or len(self.due) > 0


@dataclass
class Progress:
    """What the world did in one :meth:`LockstepWorld.progress`, in the order to publish.

    Attributes:
        truths: ``(t [ns], (M, 2) true positions [m])`` of each capture the vehicles reached.
        instants: The instants handed out.
    """

    truths: list[tuple[int, np.ndarray]] = field(default_factory=list)
    instants: list[Instant] = field(default_factory=list)


@dataclass
class _Entered:
    """An instant hand-out has passed, for physics to step to."""

    t_ns: int
    capture: tuple[Frame, MocapModel] | None  # the frame captured then, unfilled
    start: bool  # go takes effect


class LockstepWorld:
    """Vehicles and motion capture stepped from instant to instant.

    Args:
        loop: The loop (``LoopSettings``): mocap rate, latency, noise, dropout, command
            latency, seed.
        vehicle: The world's vehicle model (``vtube_sim.vehicle``).
        positions: ``(M, 2)`` initial positions [m].
        control_rate: The agents' control rate [Hz].
        phases: ``(M,)`` each agent's control phase [s] (``draw_schedule``).
        starts: ``(M,)`` when each agent starts after go [s] (``draw_schedule``).
        cmd_timeout: A vehicle whose command is older than this stops [s] (its failsafe).
        mocap_rate: Frames per second [Hz].
        links: The vehicles' command links under the scenario's faults (after go), or
            None: every link up.
    """

    def __init__(self, loop, vehicle, positions, control_rate: float, phases, starts,
                 cmd_timeout: float, mocap_rate: float, links: Links | None = None):
        self.loop, self.vehicle, self.links = loop, vehicle, links
        m = len(positions)
        self.rate, self.phases = control_rate, np.asarray(phases, float)
        self.starts = np.array([ns(x) for x in starts], dtype=np.int64)
        self.frame_period = 1.0 / mocap_rate
        self.timeout_ns = ns(cmd_timeout)
        self.latency_ns = ns(loop.command_latency)
        self.dead = np.zeros(m, bool)
        # Hand-out: the instants, the frames and who is due.
        self.t_ns = -1  # the last instant entered (none yet)
        self.origin_ns = 0  # go, once it took effect (0 before)
        self.go_ns: int | None = None  # when go takes effect, once seen
        self.started = False
        # Before go: draws of their own (the batch's start at go).
        self.mocap: MocapModel = make_mocap(loop, np.random.default_rng([loop.seed, 1]))
        self.frames = 0  # frames captured since the origin
        self.records = 0  # record instants since go
        self.grids = [Grid.of(control_rate, p) for p in self.phases]
        self.next_tick = np.array([g.first_from(0) for g in self.grids], dtype=np.int64)
        self.act_times: deque[int] = deque()  # [ns] commands that start to act, ahead
        self.awaited: set[tuple[int, int]] = set()  # (agent, instant [ns]) handed out
        self.entered: deque[_Entered] = deque()  # for physics, oldest first
        self.unfilled: deque[Frame] = deque()  # captured frames physics has not reached
        self.pending: Instant | None = None  # entered, its frames not all captured yet
        # Physics: the vehicles and the commands that act on them.
        self.state = VehicleState.at_rest(positions)
        self.p_ns = 0
        self.p_started = False
        self.commands = np.zeros((m, 2))
        self.expires = np.full(m, NEVER, dtype=np.int64)  # [ns] each command's end
        self.acting: deque[tuple[int, int, int]] = deque()  # (from [ns], agent, instant)
        self.answers: dict[tuple[int, int], np.ndarray] = {}

    # ------------------------------------------------------------------ time
    def tau(self, t_ns: int) -> float:
        """Seconds since the origin (go) of an instant."""
        return (t_ns - self.origin_ns) * 1e-9

    def _frame_ns(self) -> int:
        return self.origin_ns + ns(self.frames * self.frame_period)

    def _record_ns(self) -> int:
        return self.origin_ns + ns(self.records / RECORD_RATE) if self.started else NEVER

    def next_instant(self) -> int:
        """The next instant hand-out goes to [ns]."""
        live = ~self.dead
        return max(self.t_ns + 1, min(
            self._frame_ns(), self._record_ns(),
            int(self.next_tick[live].min()) if live.any() else NEVER,
            arrival_ns(self.mocap, self.origin_ns),
            self.act_times[0] if self.act_times else NEVER,
            self.go_ns if self.go_ns is not None and not self.started else NEVER))

    def see_go(self) -> int:
        """Go was seen now: it takes effect at the first multiple of :data:`GO_SYNC` after
        the instant handed out last [ns], which the sim announces before its clock gets
        there."""
        if self.go_ns is None:
            self.go_ns = Grid(GO_SYNC, 0).first_from(self.clock_ns + 1)
        return self.go_ns

    @property
    def clock_ns(self) -> int:
        """The sim's ``/clock``: the instant hand-out entered last, 0 before the first [ns]."""
        return max(self.t_ns, 0)

    def blocking(self) -> list[tuple[int, int]]:
        """``(agent, instant [ns])`` of the commands the vehicles cannot be stepped past
        until they arrive (the world stands still on them while hand-out cannot go on)."""
        return [(i, s) for when, i, s in self.acting if when <= self.p_ns
                and (i, s) not in self.answers and not self.dead[i]]

    # ------------------------------------------------------------------ progress
    def progress(self, until_ns: int = NEVER) -> Progress:
        """Step the vehicles as far as the commands that have arrived allow, and hand out
        every instant up to ``until_ns`` whose frames have all been captured (after go;
        before it, and to go, each instant once every agent due has answered the one
        before)."""
        out = Progress()
        for _ in range(MAX_INSTANTS):
            out.truths.extend(self._settle())
            if self.pending is not None:
                if any(f is u for f in self.pending.frames for u in self.unfilled):
                    return out  # a frame it delivers is still to be captured
                out.instants.append(self.pending)
                self.pending = None
            t_ns = self.next_instant()
            if t_ns > until_ns:
                return out
            if not self.started and (self.entered or self._acts_due() or self.awaited):
                # Before go, and at go, one instant at a time: every agent has answered
                # and the vehicles are here (a process that joins late gets the instant
                # it is asked, not one it missed).
                return out
            self.pending = self._enter(t_ns)
        return out

    def _acts_due(self) -> bool:
        return bool(self.acting) and self.acting[0][0] <= self.p_ns

    def _enter(self, t_ns: int) -> Instant:
        """Hand-out moves to ``t_ns``: go, a capture (its noise and dropouts drawn now, its
        positions when physics gets there), the frames that arrive, the agents due."""
        self.t_ns = t_ns
        start = self.go_ns is not None and not self.started and t_ns >= self.go_ns
        if start and self.go_ns is not None:
            self._start(self.go_ns)
        capture = None
        if self._frame_ns() <= t_ns:
            frame = self.mocap.schedule(self.tau(t_ns), len(self.dead))
            self.unfilled.append(frame)
            capture = (frame, self.mocap)
            self.frames += 1
        if self._record_ns() <= t_ns:
            self.records += 1
        while self.act_times and self.act_times[0] <= t_ns:
            self.act_times.popleft()
        self.entered.append(_Entered(t_ns, capture, start))
        frames = deliver_ns(self.mocap, t_ns, self.origin_ns)
        due = np.flatnonzero((self.next_tick == t_ns) & ~self.dead)
        for i in due.tolist():
            self.acting.append((t_ns + self.latency_ns, i, t_ns))
            if self.latency_ns:
                self.act_times.append(t_ns + self.latency_ns)
            self.awaited.add((i, t_ns))
            self.next_tick[i] = self.grids[i].first_from(t_ns + 1)
        return Instant(t_ns, frames, due)

    def _start(self, go_ns: int) -> None:
        """Go takes effect at ``go_ns``: the batch's time 0 (the vehicles are here)."""
        self.started = True
        self.origin_ns = go_ns
        self.frames = 0
        self.mocap = make_mocap(self.loop, draw_schedule(self.loop, len(self.phases),
                                                         self.rate).mocap)
        # The batch's world at its time 0: no command to come.
        self.acting.clear()
        self.act_times.clear()
        self.answers.clear()
        self.grids = [Grid.of(self.rate, p, self.origin_ns) for p in self.phases]
        for i, g in enumerate(self.grids):  # each from its start on, as in the batch
            self.next_tick[i] = g.first_from(self.origin_ns + self.starts[i])

    # ------------------------------------------------------------------ physics
    def _settle(self) -> list[tuple[int, np.ndarray]]:
        """Step the vehicles from instant to instant as far as the commands allow; the
        true positions of each capture reached."""
        truths: list[tuple[int, np.ndarray]] = []
        while True:
            while self._acts_due():  # the commands that act from now, in order
                _, i, s = self.acting[0]
                v = self.answers.pop((i, s), None)
                if v is None and not self.dead[i]:
                    return truths  # not arrived: the vehicles wait here
                self.acting.popleft()
                if v is not None:
                    self._act(i, v)
            if not self.entered:
                return truths
            nxt = self.entered[0]
            failsafe = int(self.expires.min())
            if failsafe < nxt.t_ns:  # a failsafe between hand-out's instants
                self._step_to(failsafe)
                self._expire()
                continue
            self.entered.popleft()
            self._step_to(nxt.t_ns)
            if nxt.start:  # every command zero, none to expire
                self.p_started = True
                self.commands[:] = 0.0
                self.expires[:] = NEVER
            if nxt.capture is not None:
                frame, model = nxt.capture
                model.fill(frame, self.state.position)
                self.unfilled.remove(frame)
                truths.append((nxt.t_ns, self.state.position.copy()))
            self._expire()

    def _step_to(self, t_ns: int) -> None:
        dt = (t_ns - self.p_ns) * 1e-9
        if dt > 0:
            self.state = self.vehicle.step(self.state, self.commands, dt)
        self.p_ns = t_ns

    def _expire(self) -> None:
        gone = self.expires <= self.p_ns
        if gone.any():
            self.commands[gone] = 0.0
            self.expires[gone] = NEVER

    def _act(self, i: int, v) -> None:
        if self.links is not None and self.p_started and \
                not self.links.up(np.array([i]), self.tau(self.p_ns))[0]:
            return  # its link is down: the vehicle never gets it
        self.commands[i] = v
        self.expires[i] = self.p_ns + self.timeout_ns

    # ------------------------------------------------------------------ the agents
    def answer(self, i: int, stamp_ns: int, velocity) -> bool:
        """Agent i's command stamped ``stamp_ns``; whether it is one awaited (a repeat or
        an old one is not)."""
        if (i, stamp_ns) not in self.awaited:
            return False
        self.awaited.discard((i, stamp_ns))
        self.answers[(i, stamp_ns)] = np.asarray(velocity, float)
        return True

    def kill(self, i: int) -> None:
        """Agent i is dead: no instant waits for it; its vehicle holds its last command
        until its failsafe."""
        self.dead[i] = True
        self.awaited = {(j, s) for j, s in self.awaited if j != i}


class Waits:
    """How long each agent the vehicles wait for has kept them waiting [s, wall].

    An agent is silent from the later of its last answer and the moment the vehicles began
    to wait for the command they wait for: an instant handed out ahead of the vehicles
    (two frontiers) counts only from when they need its command, however long ago the
    agent last answered (it had nothing to answer while the vehicles waited for another).

    Args:
        agents: How many agents.
    """

    def __init__(self, agents: int):
        self.heard = np.full(agents, -math.inf)  # [wall] each agent's last awaited command
        self.since: dict[tuple[int, int], float] = {}  # (agent, instant [ns]) -> [wall]

    def answered(self, i: int, wall: float) -> None:
        """Agent i's awaited command came at ``wall`` [s]."""
        self.heard[i] = wall

    def joined(self, i: int) -> bool:
        """Whether agent i has answered once."""
        return bool(math.isfinite(self.heard[i]))

    def update(self, blocking: list[tuple[int, int]], wall: float) -> dict[int, float]:
        """The agents of ``blocking`` (``LockstepWorld.blocking``, at ``wall`` [s]), each
        with how long it has been silent since the vehicles began to wait for it [s]."""
        self.since = {key: self.since.get(key, wall) for key in blocking}
        silent: dict[int, float] = {}
        for (i, _), began in self.since.items():
            silent[i] = max(silent.get(i, 0.0), wall - max(float(self.heard[i]), began))
        return silent
