"""The simulated world on its own clock, in lockstep with the agents (pure numpy, no ROS).

Room: layer 1 simulation, the **world** of ``vtube-sim --ros-args -p clock:=sim``; the node
(``vtube_sim.sim_node``) only moves its frames, instants and commands over ROS. Time is
integer nanoseconds and only this class advances it, from one instant of the world to the
next: a motion capture frame captured or delivered, an agent's control instant, a command
that starts to act, a failsafe that stops a vehicle. It never goes past an agent's control
instant until that agent's command for the instant has arrived (:meth:`waiting`), so the
flight is the same however long the agents take to compute.

After go the world is the batch simulator's real loop (``vtube_sim.batch``), instant for
instant: go takes effect at the first whole second of simulated time after the sim saw it
(:data:`GO_SYNC`; the sim announces the instant to the agents before its clock reaches it);
from there frames are captured every ``1 / mocap_rate`` with the batch's noise and dropout
draws (``draw_schedule``), each process ticks at its phase plus whole periods, and a
command acts from its instant plus ``command_latency``, in order. Before go the world is
at rest and its frames have draws of their own.
"""

from __future__ import annotations

from collections import deque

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
        self.state = VehicleState.at_rest(positions)
        m = len(self.state.position)
        self.commands = np.zeros((m, 2))
        self.rate, self.phases = control_rate, np.asarray(phases, float)
        self.starts = np.array([ns(x) for x in starts], dtype=np.int64)
        self.frame_period = 1.0 / mocap_rate
        self.timeout_ns = ns(cmd_timeout)
        self.latency_ns = ns(loop.command_latency)
        self.t_ns = 0
        self.origin_ns = 0  # go, once it took effect (0 before)
        self.go_ns: int | None = None  # when go takes effect, once seen
        self.started = False
        # Before go: draws of their own (the batch's start at go).
        self.mocap: MocapModel = make_mocap(loop, np.random.default_rng([loop.seed, 1]))
        self.frames = 0  # frames captured since the origin
        self.records = 0  # record instants since go
        self.grids = [Grid.of(control_rate, p) for p in self.phases]
        self.next_tick = np.array([g.first_from(0) for g in self.grids], dtype=np.int64)
        self.answered = np.zeros(m, bool)  # for the instant next_tick
        self.answers: list = [None] * m
        self.dead = np.zeros(m, bool)
        self.expires = np.full(m, NEVER, dtype=np.int64)  # [ns] each command's end
        self.acting: deque[tuple[int, int, np.ndarray]] = deque()  # (from [ns], agent, v)
        self.captured: np.ndarray | None = None  # true positions of this instant's capture

    # ------------------------------------------------------------------ time
    def tau(self, t_ns: int) -> float:
        """Seconds since the origin (go) of an instant."""
        return (t_ns - self.origin_ns) * 1e-9

    def _frame_ns(self) -> int:
        return self.origin_ns + ns(self.frames * self.frame_period)

    def _record_ns(self) -> int:
        return self.origin_ns + ns(self.records / RECORD_RATE) if self.started else NEVER

    def next_instant(self) -> int:
        """The next instant of the world [ns]."""
        live = ~self.dead
        return max(self.t_ns, min(
            self._frame_ns(), self._record_ns(),
            int(self.next_tick[live].min()) if live.any() else NEVER,
            arrival_ns(self.mocap, self.origin_ns),
            self.acting[0][0] if self.acting else NEVER,
            self.go_ns if self.go_ns is not None and not self.started else NEVER,
            int(self.expires.min())))

    def see_go(self) -> int:
        """Go was seen now: it takes effect at the first multiple of :data:`GO_SYNC` after
        now [ns], which the sim announces before its clock gets there."""
        if self.go_ns is None:
            self.go_ns = Grid(GO_SYNC, 0).first_from(self.t_ns + 1)
        return self.go_ns

    def waiting(self) -> np.ndarray:
        """The agents whose command for this instant has not arrived."""
        return np.flatnonzero((self.next_tick == self.t_ns) & ~self.answered & ~self.dead)

    # ------------------------------------------------------------------ an instant
    def advance(self, t_ns: int) -> list[Frame]:
        """Move the world to ``t_ns`` and do what happens then, up to the agents' steps:
        go, a capture (:attr:`captured`), the frames that arrive (returned, to be
        published before the instant), failsafes, commands that start to act."""
        dt = (t_ns - self.t_ns) * 1e-9
        if dt > 0:
            self.state = self.vehicle.step(self.state, self.commands, dt)
        self.t_ns = t_ns
        if self.go_ns is not None and not self.started and t_ns >= self.go_ns:
            self._start(self.go_ns)
        self.captured = None
        if self._frame_ns() <= t_ns:
            self.mocap.capture(self.tau(t_ns), self.state.position)
            self.captured = self.state.position.copy()
            self.frames += 1
        if self._record_ns() <= t_ns:
            self.records += 1
        delivered = deliver_ns(self.mocap, t_ns, self.origin_ns)
        gone = self.expires <= t_ns
        if gone.any():
            self.commands[gone] = 0.0
            self.expires[gone] = NEVER
        while self.acting and self.acting[0][0] <= t_ns:
            _, i, v = self.acting.popleft()
            self._act(i, v)
        return delivered

    def _start(self, go_ns: int) -> None:
        """Go takes effect at ``go_ns``: the batch's time 0."""
        self.started = True
        self.origin_ns = go_ns
        self.frames = 0
        self.mocap = make_mocap(self.loop, draw_schedule(self.loop, len(self.phases),
                                                         self.rate).mocap)
        # The batch's world at its time 0: every command zero, none to expire or to come.
        self.commands[:] = 0.0
        self.expires[:] = NEVER
        self.acting.clear()
        self.grids = [Grid.of(self.rate, p, self.origin_ns) for p in self.phases]
        for i, g in enumerate(self.grids):  # each from its start on, as in the batch
            self.next_tick[i] = g.first_from(self.origin_ns + self.starts[i])

    def answer(self, i: int, stamp_ns: int, velocity) -> bool:
        """Agent i's command stamped ``stamp_ns``; whether it is the one awaited (a
        repeat or an old one is not)."""
        if self.dead[i] or stamp_ns != self.next_tick[i] or self.answered[i]:
            return False
        self.answered[i] = True
        self.answers[i] = np.asarray(velocity, float)
        return True

    def step(self) -> None:
        """The commands of the agents due now that have answered act from now (and
        ``command_latency`` later), and their next instants follow; an agent that has not
        answered stays due (:meth:`next_instant` stays here)."""
        due = np.flatnonzero((self.next_tick == self.t_ns) & self.answered & ~self.dead)
        for i in due:
            if self.latency_ns:
                self.acting.append((self.t_ns + self.latency_ns, int(i), self.answers[i]))
            else:
                self._act(int(i), self.answers[i])
            self.answered[i] = False
            self.next_tick[i] = self.grids[i].first_from(self.t_ns + 1)

    def _act(self, i: int, v) -> None:
        if self.links is not None and self.started and \
                not self.links.up(np.array([i]), self.tau(self.t_ns))[0]:
            return  # its link is down: the vehicle never gets it
        self.commands[i] = v
        self.expires[i] = self.t_ns + self.timeout_ns

    def kill(self, i: int) -> None:
        """Agent i is dead: no instant waits for it; its vehicle holds its last command
        until its failsafe."""
        self.dead[i] = True
        self.answered[i] = False
