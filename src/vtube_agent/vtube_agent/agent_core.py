"""One agent's cached inputs, estimates, failsafes and control step, without ROS.

Room: layer 1 logic behind the agent node (and the batch simulator's real-loop agents). The
node's neighbour source and callbacks hand decoded inputs to :class:`AgentCore` with their
receive time and measured age; its control job calls :meth:`AgentCore.step`. Keeping this
free of rclpy makes every failsafe testable with plain numbers.

A step: estimate the own state now and every neighbour's (``vtube_agent.own_model``,
``vtube_agent.tracker``), locate the own position, apply the failsafes, run the law on the
**lead points** (``p + T v``, the single integrators the paper's guarantee is for), guard
the command for one control period (``vtube_agent.guard``), and remember it (the own model
needs every command sent).

Failsafes (each reported in the returned :class:`Step`):

* no tube yet, or the own pose missing or older than ``pose_timeout``: hover (zero command);
* a tube the agent's radii do not fit (Theorem 2 (iii)): refused, the last good one kept;
* a neighbour track older than ``neighbour_timeout``: dropped;
* a non-finite pose, or one in another frame than the tube's: ignored and reported;
* an own pose far from its prediction: suspect, not believed until it stays put;
* stamps in the future or implausibly old (clocks not synchronised): timed by arrival with
  ``latency_bound`` instead, and reported;
* own position outside the tube: behind the start line between the legs, or beyond a leg by
  at most ``recover_distance``: fly back in (the keeping term points inwards); farther:
  hover, error.

Operator gates (``/vtube/command``, ``/vtube/heartbeat``): with ``autostart`` false the agent
hovers, "waiting for go", until ``go``; ``hold`` makes it hover where it is until the next
``go``; with ``heartbeat_timeout`` set it holds while the operator's heartbeat is silent for
longer than that; after ``go`` it waits ``start_delay`` before flying.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from vtube_agent.arrays import per_row
from vtube_agent.detour import PLANS_PER_STEP, HeldUp, detour, held_up_note, way_round
from vtube_agent.flight import LAND, Flight
from vtube_agent.guard import Guard, smallest_gaps
from vtube_agent.laws import Law, law_class
from vtube_agent.own_model import OwnEstimate, OwnModel
from vtube_agent.stats import percentiles
from vtube_agent.tracker import NeighbourTracker
from vtube_msgs_py.exit_area import (
    REST_SPEED,
    ExitArea,
    airspace_distance,
    boundary_segments,
    make_exit_area,
)
from vtube_msgs_py.settings import AgentSettings
from vtube_msgs_py.topics import GO, HOLD
from vtube_msgs_py.tube import Tube, TubeError

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels
#: How long a rejected input keeps the status at WARN [s].
REJECT_MEMORY = 2.0
#: Pose stamps more than this ahead of the receive clock mean unsynchronised clocks [s].
CLOCK_TOLERANCE = 0.05
#: Neighbours farther than this many ``r_a + r_s`` from the agent are not tracked.
TRACK_RANGE = 4.0
#: The guard's horizon is the longest of the nominal control period and this quantile of
#: the last PERIOD_WINDOW measured periods: on a loaded machine a period runs long, and the
#: command is held that long; plus this quantile of how late the last commands were
#: published after their step (the node says when, ``AgentCore.sent``).
PERIOD_QUANTILE, PERIOD_WINDOW = 99.0, 250
#: A process that falls behind slows its agents: while the measured periods' 90th
#: percentile exceeds this many nominal periods (an overload: a tenth of the periods long;
#: a rarer stall is what the guard's horizon, their 99th percentile, covers), an agent's
#: speed limit is scaled by ``OVERLOAD_SLACK * control_period / p90``, so that an
#: overloaded host turns into slowness, not contact. (With the median, 100 agents on 2
#: cores came within 0.977 x 2 r_s; with the 99th percentile, passing stalls of a loaded
#: machine slowed agents to a crawl.)
OVERLOAD_SLACK, OVERLOAD_QUANTILE = 2.0, 90.0
#: The most laws, flights and guards a host keeps for the tubes its agents flew (a live
#: tube server may send many); past it the host builds them again.
SHARED_LIMIT = 64


def _exit_key(exit_area: ExitArea | None):
    if exit_area is None:
        return None
    return (exit_area.polygon.tobytes(), exit_area.slots.tobytes())



@dataclass
class Step:
    """Result of one control step.

    Attributes:
        velocity: Command in the tube frame ``(2,)`` [m/s].
        output: What to publish: ``velocity`` (world) or the body-frame, scaled command.
        level: ``OK``, ``WARN`` or ``ERROR``.
        message: Human-readable state.
        state: One word: ``flying``, ``held_up`` (flying, but held up: see
            ``vtube_agent.detour``), ``hovering``, ``arrived`` (flying on), ``parking``,
            ``parked``, ``landed``, ``waiting``, ``holding``, ``error``.
        pose_age: Age of the newest believed own pose [s], None without one.
        neighbours: Neighbours used.
        quadrangle: Quadrangle the agent is in (1..N, N+1 after arrival), 0 if unknown.
        guarded: How much the guard took off the law's command [m/s].
        land: Ask the vehicle to land now (once, when a ``land`` agent has parked).
        slot: The parking slot ``(2,)`` [m] while parking or parked, else None.
        estimate: The agent's own position estimate the law planned with ``(2,)`` [m],
            None when it did not fly the law.
        uncertainty: Of that estimate [m].
        horizon: The guard's horizon for this command [s] (0: not guarded).
        gap: The smallest gap to a neighbour the guard saw, ``|p_i - p_j| - 2 r_s - e_i -
            e_j`` [m] (inf: none; NaN: not asked for, ``AgentCore.reports_gap``).
    """

    velocity: np.ndarray
    output: np.ndarray
    level: int
    message: str
    state: str = "hovering"
    pose_age: float | None = None
    neighbours: int = 0
    quadrangle: int = 0
    guarded: float = 0.0
    land: bool = False
    slot: np.ndarray | None = None
    estimate: np.ndarray | None = None
    uncertainty: float = 0.0
    horizon: float = 0.0
    gap: float = math.inf


@dataclass
class _Plan:
    """An agent's step between its failsafes and its law: who, its own estimate now,
    whether it is inside the airspace, its speed limit [m/s], the status so far and the
    Step's extra fields."""

    core: AgentCore
    own: OwnEstimate
    inside: bool
    speed: float
    level: int
    message: str
    info: dict
    state: str = "flying"


class AgentCore:
    """Cached inputs and the control step of one agent.

    Args:
        name: Agent name.
        max_speed: ``v_m,i`` [m/s].
        safety_radius: ``r_s`` [m].
        avoidance_radius: ``r_a`` [m].
        settings: What the agent is told besides its law.
        law: Control law name.
        law_settings: The law's settings mapping.
        control_period: Nominal time between two steps [s]; the guard's horizon is this or
            the measured periods' 99th percentile, whichever is longer.
        tracker: A neighbour tracker shared with the other agents of one host
            (``vtube_agent.hosting``), made with :meth:`make_tracker` for the same settings;
            default its own.
        own_key: The key of its own pose among keyed neighbour poses (its pose topic),
            which is never a neighbour.
    """

    def __init__(self, name: str, max_speed: float, safety_radius: float,
                 avoidance_radius: float, settings: AgentSettings | None = None,
                 law: str = "modified", law_settings: dict | None = None,
                 control_period: float = 0.02, tracker: NeighbourTracker | None = None,
                 own_key: str | None = None):
        if not name:
            raise ValueError("name: must not be empty")
        for key, value in (("max_speed", max_speed), ("control_period", control_period)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key}: must be finite and > 0, got {value!r}")
        self.name = name
        self.max_speed = float(max_speed)
        self.safety_radius = float(safety_radius)
        self.avoidance_radius = float(avoidance_radius)
        self.settings = settings or AgentSettings()
        if not avoidance_radius > safety_radius > 0:
            raise ValueError(f"avoidance_radius: {avoidance_radius!r} m must be greater than "
                             f"safety_radius {safety_radius!r} m (> 0)")
        self.law_class = law_class(law)
        self.law_settings = self.law_class.Settings.from_mapping(law_settings or {},
                                                                 "controller")
        self.control_period = float(control_period)
        self.law: Law | None = None
        self.flight: Flight | None = None
        self.exit_missing: str | None = None
        s = self.settings
        self.track_range = TRACK_RANGE * (self.avoidance_radius + self.safety_radius)
        #: The fastest a late neighbour may fly [m/s] (``neighbour_speed``, else ``v_m``).
        self.neighbour_speed = self.max_speed if s.neighbour_speed is None else \
            float(s.neighbour_speed)
        #: Whether its steps report the smallest gap the guard saw (``Step.gap``; a few
        #: numpy calls per step, for a flight log: ``vtube_agent.flight_log``).
        self.reports_gap = False
        if tracker is not None and tracker_key(tracker) != self.tracker_settings():
            raise ValueError(f"{name}: a shared neighbour tracker needs the same gate, "
                             f"neighbour_timeout, response_time and latency_bound: "
                             f"{tracker_key(tracker)} against {self.tracker_settings()}")
        self.tracker = tracker if tracker is not None else self.make_tracker()
        self.own_key = own_key
        #: Laws, flights and guards by tube, shared with the agents of its host
        #: (``AgentGroup``, stateless laws only): alone, its own.
        self.shared: dict = {}
        self.tube_key: tuple | None = None  # the tube it flies, as ``shared`` keys it
        self.guard: Guard | None = None
        self.frame_id: str | None = None
        self.tube_refusal: str | None = None
        # Operator gates: the swarm command and when it came, the last heartbeat.
        self.command = GO if self.settings.autostart else None
        self.command_at: float | None = None  # autostart: the first step
        self.heartbeat_at = -math.inf
        self.reset_flight()

    def reset_flight(self) -> None:
        """Forget every input and every step (own poses, timing, notes, arrival), keeping
        the tube, the law and the operator's gates: a flight that starts now, as the batch
        simulator's agents start at its time 0 (a simulated run's go; the tracker of a host
        is renewed by ``AgentGroup.reset_flight``)."""
        s = self.settings
        self.own = OwnModel(s.response_time, s.jump_threshold, s.jump_confirm,
                            s.command_timeout, s.pose_timeout)
        self.landed = False
        self.yaw = 0.0
        self.arrived = False
        self.rejected = 0
        # Notes (text, time) that keep the status at WARN for REJECT_MEMORY.
        self.last_reject: tuple[str | None, float] = (None, -math.inf)
        self.clock_note: tuple[str | None, float] = (None, -math.inf)
        self.jump_note: tuple[str | None, float] = (None, -math.inf)
        self.last_age = math.nan  # measured age of the newest own pose at arrival [s]
        self._last_step: float | None = None  # when the last step was taken [s]
        self._periods: deque[float] = deque(maxlen=PERIOD_WINDOW)  # between the steps [s]
        self.horizon = self.control_period
        self.typical_period = self.control_period  # OVERLOAD_QUANTILE of the periods [s]
        # How long after its step each command was published (sent()), and their
        # PERIOD_QUANTILE [s]: a command acts that much later, and so that much longer.
        self._lags: deque[float] = deque(maxlen=PERIOD_WINDOW)
        self.publish_lag = 0.0
        self.steps = 0
        self.held = HeldUp(s.held_up_after, self.safety_radius)

    # --------------------------------------------------------------------- inputs
    @property
    def tube(self) -> Tube | None:
        return None if self.law is None else self.law.tube

    def set_tube(self, tube: Tube, exit_area: ExitArea | None = None) -> bool:
        """Use a new tube (and its exit area, or None) from now on (a live update), unless
        the agent's radii do not fit it: then it is refused, the last good tube stays, and
        :attr:`tube_refusal` says why. Returns whether it was taken. An agent told to
        ``park`` or ``land`` waits while it has no exit area."""
        key = None
        if self.law_class.neighbour_lists:
            # Agents of one host that fly the same tube share one law, flight and guard,
            # and are stepped in one call (step_cores).
            key = (self.law_class, tube, self.safety_radius, self.avoidance_radius,
                   self.law_settings, self.settings.on_arrival, _exit_key(exit_area))
            if key in self.shared:
                self.law, self.flight, self.guard, self.exit_missing = self.shared[key]
                self.frame_id, self.tube_refusal, self.tube_key = tube.frame_id, None, key
                return True
        try:
            law = self.law_class(tube, self.safety_radius, self.avoidance_radius,
                                 self.law_settings)
        except TubeError as exc:
            self.tube_refusal = (f"refused a tube too narrow for r_s = "
                                 f"{self.safety_radius:g} m, r_a = "
                                 f"{self.avoidance_radius:g} m: {exc}")
            return False
        try:
            flight = Flight(law, exit_area, self.settings.on_arrival)
            self.exit_missing = None
        except ValueError as exc:
            flight = Flight(law, None, "fly_on")
            self.exit_missing = str(exc)
        self.law, self.flight, self.tube_refusal = law, flight, None
        self.frame_id = tube.frame_id
        self.guard = Guard(boundary_segments(tube, exit_area), self.safety_radius,
                           split=law.guard_split())
        self.tube_key = key
        self._keep()
        return True

    def join(self, shared: dict) -> None:
        """Share laws, flights and guards with a host (``AgentGroup``) from now on: its
        ``shared``, and, for the tube it already flies, the host's objects if it has them."""
        self.shared = shared
        if self.tube_key is not None and self.tube_key in shared:
            self.law, self.flight, self.guard, self.exit_missing = shared[self.tube_key]
        else:
            self._keep()

    def _keep(self) -> None:
        """Keep this tube's law, flight and guard in ``shared`` for the host's agents."""
        if self.tube_key is not None:
            if len(self.shared) >= SHARED_LIMIT:
                self.shared.clear()
            self.shared[self.tube_key] = (self.law, self.flight, self.guard, self.exit_missing)

    def on_command(self, command: str, now: float) -> None:
        """The swarm command (``go`` or ``hold``) arrived at ``now`` [s]."""
        if command not in (GO, HOLD):
            self.reject(f"swarm command: not go or hold: {command!r}", now)
            return
        if command != self.command:
            self.command, self.command_at = command, now

    def on_heartbeat(self, now: float) -> None:
        """The operator's heartbeat arrived at ``now`` [s]."""
        self.heartbeat_at = now

    def _gate(self, now: float) -> Step | None:
        """A hover while the operator has not let the agent fly, or None."""
        s = self.settings
        if self.command is None:
            return self._hover(OK, "waiting for go", "waiting")
        if self.command == HOLD:
            return self._hover(OK, "holding: told to hold, until go", "holding")
        if s.heartbeat_timeout is not None and now - self.heartbeat_at > s.heartbeat_timeout:
            silent = "never heard" if self.heartbeat_at == -math.inf else \
                f"silent for {now - self.heartbeat_at:.2f} s"
            return self._hover(WARN, f"holding: operator heartbeat {silent} "
                                     f"(heartbeat_timeout {s.heartbeat_timeout:g} s)", "holding")
        if self.command_at is None:
            self.command_at = now
        wait = self.command_at + s.start_delay - now
        if wait > 0:
            return self._hover(OK, f"waiting: start_delay, flying in {wait:.2f} s", "waiting")
        return None

    def reject(self, reason: str, now: float) -> None:
        """Count an input that could not be used (reported in the status)."""
        self.rejected += 1
        self.last_reject = (f"ignored input: {reason}", now)

    def _capture_time(self, age: float, received: float) -> float:
        """When a pose was captured, on the receive clock: its measured age (stamp against
        receive time) or the declared bound, whichever is larger; a stamp in the future or
        older than ``pose_timeout`` means the clocks disagree, and the bound is used."""
        bound = self.settings.latency_bound
        if age < -CLOCK_TOLERANCE or age > self.settings.pose_timeout:
            where = "in the future" if age < 0 else "old on arrival"
            self.clock_note = (f"pose stamps are {abs(age):.3f} s {where}: clocks not "
                               f"synchronised? timing poses by arrival with latency_bound "
                               f"{bound:g} s", received)
            return received - bound
        return received - max(age, bound)

    def _usable(self, position, frame_id: str, now: float, what: str) -> np.ndarray | None:
        position = np.asarray(position, dtype=float)
        # A pose's (2,) position checked with math: np.isfinite costs more than the rest.
        finite = math.isfinite(position[0]) and math.isfinite(position[1]) \
            if position.shape == (2,) else bool(np.all(np.isfinite(position)))
        if not finite:
            self.reject(f"{what}: non-finite position {position.tolist()}", now)
            return None
        if self.frame_id is not None and frame_id and frame_id != self.frame_id:
            self.reject(f"{what}: frame {frame_id!r} is not the tube frame "
                        f"{self.frame_id!r}", now)
            return None
        return position

    def on_own_pose(self, position, yaw: float, frame_id: str, age: float,
                    received: float) -> None:
        """Own pose ``(2,)`` [m], yaw [rad], measured age at arrival [s], receive time [s]."""
        p = self._usable(position, frame_id, received, "own pose")
        if p is None:
            return
        if not math.isfinite(yaw):
            self.reject(f"own pose: non-finite yaw {yaw!r}", received)
            return
        self.last_age = age
        verdict = self.own.pose(self._capture_time(age, received), p)
        if verdict == "ok":
            self.yaw = yaw
        elif verdict == "jump":
            self.yaw = yaw
            self.jump_note = (f"own pose jumped by {self.own.residual:.2f} m (more than "
                              f"{self.settings.jump_threshold:g} m) and stayed: believed "
                              f"after {self.settings.jump_confirm:g} s", received)

    def tracker_settings(self) -> tuple[float, float, float, float]:
        """``(gate, neighbour_timeout, response_time, latency_bound)`` of its neighbour
        tracker: agents with the same ones can share one (``vtube_agent.hosting``),
        whatever their speeds. A neighbour whose newest pose is older than the declared
        latency is uncertain by as far as it could have flown off its line since, at up to
        :attr:`neighbour_speed`, which each agent applies to the tracks it sees."""
        s = self.settings
        return (min(s.jump_threshold, self.safety_radius), s.neighbour_timeout,
                s.response_time, s.latency_bound)

    def make_tracker(self) -> NeighbourTracker:
        gate, timeout, response_time, latency_bound = self.tracker_settings()
        return NeighbourTracker(gate=gate, timeout=timeout, response_time=response_time,
                                latency_bound=latency_bound, stale_speed=self.neighbour_speed)

    def frame_capture(self, positions: np.ndarray, frame_id: str, age: float,
                      received: float, bad: int = 0) -> float | None:
        """Check a pose frame for this agent (``bad`` non-finite entries, its frame):
        report what is wrong; its capture time on the receive clock, or None if it must
        not be used."""
        if bad:
            self.reject(f"pose array: {bad} non-finite entries", received)
        if self.frame_id is not None and frame_id and frame_id != self.frame_id:
            self.reject(f"pose array: frame {frame_id!r} is not the tube frame "
                        f"{self.frame_id!r}", received)
            return None
        return self._capture_time(age, received)

    def on_pose_frame(self, positions, frame_id: str, age: float, received: float) -> None:
        """Every agent's position ``(K, 2)`` [m] in one anonymous frame (a ``PoseArray``):
        all of them tracked (non-finite entries dropped), the agent itself among them; at
        each step the track nearest its own position within ``r_s`` is the agent itself,
        and the others within reach are its neighbours."""
        observe_frame([self], positions, frame_id, age, received)

    def on_neighbour_pose(self, key: str, position, frame_id: str, age: float,
                          received: float) -> None:
        """One neighbour's position from its own topic ``key`` (its own, ``own_key``, is
        tracked but never a neighbour)."""
        observe_keyed([self], key, position, frame_id, age, received)

    # ------------------------------------------------------------------------ step
    def _hover(self, level: int, message: str, state: str = "hovering", **kw) -> Step:
        zero = np.zeros(2)
        return Step(zero, zero.copy(), level, message, state, **kw)

    def step(self, now: float) -> Step:
        """The command for this instant ``now`` [s, the receive clock]; it is remembered as
        sent (the own model integrates it). A host of several agents steps them together
        with :func:`step_cores`, which gives each what this gives it alone."""
        return step_cores([self], now)[0]

    def _begin(self, now: float) -> Step | _Plan:
        """First half of a step: the failsafes and gates (a final Step), or what the law
        needs (a plan)."""
        if self._last_step is not None:
            self._periods.append(now - self._last_step)
        self._last_step = now
        self.steps += 1
        if self.steps % 10 == 0:
            typical, p99 = percentiles(self._periods, (OVERLOAD_QUANTILE, PERIOD_QUANTILE))
            self.horizon = max(self.control_period, float(p99))
            self.typical_period = max(self.control_period, float(typical))
            if self._lags:
                self.publish_lag = float(percentiles(self._lags, (PERIOD_QUANTILE,))[0])
        if self.law is None:
            return self._hover(WARN, "hovering: no tube received yet", "waiting")
        if not self.own.has_pose:
            return self._hover(WARN, "hovering: no own pose received yet", "waiting")
        if self.landed:
            return self._hover(OK, "landed in its parking slot", "landed")
        if self.exit_missing and not self.arrived:
            return self._hover(WARN, f"waiting: {self.exit_missing}", "waiting")
        if (gated := self._gate(now)) is not None:
            return gated
        s = self.settings
        age = now - self.own.last_capture
        if age > s.pose_timeout:
            suspect = "" if self.own.suspect_since is None else \
                f"; newer poses are suspect (more than {s.jump_threshold:g} m from the " \
                f"prediction since {now - self.own.suspect_since:.2f} s)"
            return self._hover(WARN, f"hovering: own pose is {age:.3f} s old "
                                     f"(pose_timeout {s.pose_timeout:g} s){suspect}",
                               pose_age=age)
        tube, flight = self.law.tube, self.flight
        # Planned for the moment the vehicle will act on this command.
        own = self.own.estimate(now + s.command_latency)
        q, violation = tube.locate_one(own.position, self.law.arrival_tolerance)
        self.arrived = self.arrived or q > tube.n_quads
        info = {"pose_age": age, "quadrangle": q}
        if self.arrived and not flight.parks:
            info["neighbours"] = 0
            t_n = tube.forward_normals[-1]
            past = float(t_n @ (own.position - tube.left[-1]))
            if past >= s.exit_distance:
                return self._hover(OK, f"arrived: hovering {past:.2f} m past the finishing "
                                       f"line", "arrived", **info)
            velocity = self.max_speed * t_n
            return self._flying(velocity, OK, "arrived: leaving the tube along t_c,N",
                                "arrived", info)
        level, message = OK, f"flying in quadrangle {q}"
        exit_area = flight.exit_area if self.arrived else None
        inside = violation <= 0.0 or (exit_area is not None and bool(
            exit_area.contains(own.position[None])[0]))
        if not inside:
            if tube.in_start_extension(own.position[None])[0]:
                message = "behind the start line: flying into the tube"
            else:
                beyond = -float(airspace_distance(tube, exit_area, own.position[None])[0])
                where = f"outside the tube at ({own.position[0]:.3f}, {own.position[1]:.3f})" \
                        f", {beyond:.3f} m beyond its boundary"
                if beyond > s.recover_distance:
                    return self._hover(ERROR, f"hovering: {where} (recover_distance "
                                              f"{s.recover_distance:g} m)", "error", **info)
                level, message = WARN, f"{where}: flying back in"
        if self.own.suspect_since is not None:
            note = (f"own pose suspect for {now - self.own.suspect_since:.2f} s "
                    f"({self.own.residual:.2f} m from its prediction, more than "
                    f"{s.jump_threshold:g} m): flying on the model")
            level, message = max(level, WARN), f"{message}; {note}"
        limit = self.speed_limit()
        if limit < self.max_speed:
            level = max(level, WARN)
            message = (f"{message}; slowed to {limit:.2f} m/s: control period p90 "
                       f"{self.typical_period * 1e3:.0f} ms, nominal "
                       f"{self.control_period * 1e3:.0f} ms (the host falls behind)")
        return _Plan(self, own, inside, limit, level, message, info)

    def _end(self, result: Step, now: float) -> Step:
        """Last half: the notes that keep the status at WARN, and the command remembered."""
        notes = [text for text, at in (self.last_reject, self.clock_note, self.jump_note)
                 if text is not None and now - at <= REJECT_MEMORY]
        if self.tube_refusal:
            notes.append(self.tube_refusal)
        if notes:
            result.level = max(result.level, WARN)
            result.message = "; ".join([result.message, *notes])
        self.own.command(now + self.settings.command_latency, self._world(result.output))
        return result

    def sent(self, at: float) -> None:
        """The last step's command was published at ``at`` [s, the receive clock], after
        the instant it was computed for: the own model has the vehicle follow the previous
        command until then, and ``command_latency`` more. (On a saturated host an agent's
        command leaves tens of milliseconds after its tick.) The guard's horizon grows by
        how late commands recently left (:attr:`publish_lag`): the vehicle holds a command
        until its failsafe (``command_timeout``) counted from when it arrived, not from the
        step."""
        self.own.sent(at + self.settings.command_latency)
        if self._last_step is not None:
            self._lags.append(max(0.0, at - self._last_step))

    @property
    def guard_horizon(self) -> float:
        """How long the guard takes this agent's next command to act [s]: the longest of
        the measured periods (:attr:`horizon`), the last one and the vehicle's
        ``command_timeout``, plus how late commands recently left (:attr:`publish_lag`, or
        the last one if later). The last ones count at once: when a host starts to starve
        (at go, every agent starts computing), the percentiles lag behind."""
        periods, lags = self._periods, self._lags
        return max(self.horizon, periods[-1] if periods else 0.0,
                   self.settings.command_timeout) + \
            max(self.publish_lag, lags[-1] if lags else 0.0)

    def speed_limit(self) -> float:
        """``v_m``, scaled down while this agent's process falls behind (see
        :data:`OVERLOAD_SLACK`) [m/s]."""
        return self.max_speed * min(1.0, OVERLOAD_SLACK * self.control_period /
                                    self.typical_period)

    def neighbour_mask(self, own_position: np.ndarray, now: float) -> np.ndarray:
        """Which of the tracker's estimates at ``now`` (``tracker.estimates(now)``, its
        fresh tracks) are this agent's neighbours (see :func:`neighbour_masks`)."""
        views = self.tracker.views([now])
        mask = neighbour_masks([self], np.asarray(own_position, float)[None], views.position,
                               views.fresh)[0]
        return mask[views.fresh[0]]

    def _finish(self, plan: _Plan, velocity: np.ndarray, nominal: np.ndarray,
                slot: int) -> Step:
        """The step of a plan, given the guarded command, the law's and the slot."""
        info = plan.info
        info["guarded"] = float(np.hypot(*(nominal - velocity)))
        if slot >= 0:
            return self._parking(velocity, plan.own, slot, plan.level, plan.message, info)
        if self.arrived and self.flight.parks:
            # More agents past the finishing line than the exit area has slots (the area
            # was made for fewer): stay, rather than fly on into whatever lies beyond.
            return self._hover(WARN, f"hovering: no free slot in the exit area "
                                     f"({len(self.flight.parking.slots)} slots, all taken)",
                               "hovering", **info)
        return self._flying(velocity, plan.level, plan.message, plan.state, info)

    def _parking(self, velocity, own, slot: int, level, message, info) -> Step:
        """Past the finishing line: fly to the slot; parked once near it and at rest; a
        ``land`` agent then asks its vehicle to land, once, and stays landed."""
        parking = self.flight.parking
        target = parking.slots[slot]
        off = float(np.hypot(*(own.position - target)))
        info["slot"] = target.copy()
        # Parked when its estimate is, and it no longer asks to move either.
        if parking.parked(own.position[None], own.velocity[None], np.array([slot]))[0] and \
                float(np.hypot(*velocity)) <= REST_SPEED:
            if self.flight.on_arrival == LAND:
                self.landed = True
                return self._hover(level, f"landing in slot {slot} at ({target[0]:.2f}, "
                                          f"{target[1]:.2f})", "landed", land=True, **info)
            return self._flying(velocity, level, f"parked in slot {slot} at "
                                f"({target[0]:.2f}, {target[1]:.2f})", "parked", info)
        message = message.replace(f"flying in quadrangle {info['quadrangle']}",
                                  f"parking: slot {slot} at ({target[0]:.2f}, "
                                  f"{target[1]:.2f}), {off:.2f} m away")
        return self._flying(velocity, level, message, "parking", info)

    def _flying(self, velocity, level, message, state, info) -> Step:
        return Step(velocity, self.output(velocity), level, message, state, **info)

    def output(self, velocity: np.ndarray) -> np.ndarray:
        """The command to publish for a tube-frame velocity, per ``cmd_mode``."""
        if self.settings.cmd_mode == "world":
            return np.asarray(velocity, dtype=float).copy()
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        body = np.array([c * velocity[0] + s * velocity[1], -s * velocity[0] + c * velocity[1]])
        return np.clip(body * self.settings.body_scale, -1.0, 1.0)

    def _world(self, output: np.ndarray) -> np.ndarray:
        """The tube-frame velocity the vehicle is asked for by a published ``output``."""
        if self.settings.cmd_mode == "world":
            return output
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        body = output / self.settings.body_scale
        return np.array([c * body[0] - s * body[1], s * body[0] + c * body[1]])


def tracker_key(tracker: NeighbourTracker) -> tuple[float, float, float, float]:
    """``(gate, timeout, response_time, latency_bound)`` of a tracker (see
    ``AgentCore.tracker_settings``)."""
    return (tracker.gate, tracker.timeout, tracker.response_time, tracker.latency_bound)


def observe_frame(cores: list[AgentCore], positions, frame_id: str, age: float,
                  received: float) -> None:
    """A pose frame (see ``AgentCore.on_pose_frame``) for agents that share one tracker:
    each checks it and reports what is wrong; it is tracked once, if any may use it."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    bad = int((~np.isfinite(positions).all(axis=1)).sum())
    captures = [c.frame_capture(positions, frame_id, age, received, bad) for c in cores]
    capture = next((c for c in captures if c is not None), None)
    if capture is not None:
        cores[0].tracker.observe_frame(capture, positions)


def observe_keyed(cores: list[AgentCore], key: str, position, frame_id: str, age: float,
                  received: float) -> None:
    """One body's pose from its own topic (see ``AgentCore.on_neighbour_pose``) for agents
    that share one tracker: each checks it; it is tracked once, and a jump is noted by
    all."""
    usable = [c for c in cores if c._usable(position, frame_id, received, key) is not None]
    if not usable:
        return
    tracker = cores[0].tracker
    if not tracker.observe_keyed(key, usable[0]._capture_time(age, received),
                                 np.asarray(position, dtype=float)):
        for c in cores:
            c.jump_note = (f"{key} jumped by more than {tracker.gate:g} m: its track starts "
                           f"over", received)


def neighbour_masks(cores: list[AgentCore], own_positions: np.ndarray, position: np.ndarray,
                    fresh: np.ndarray) -> np.ndarray:
    """``(len(cores), n)``: which of the shared tracker's ``n`` tracks are each agent's
    neighbours now (``position`` ``(len(cores), n, 2)`` and ``fresh``: the tracks carried to
    each agent's instant). Fresh; not itself (its own key; among anonymous tracks, the one
    nearest its own position ``own_positions[a]`` within ``r_s``); within ``track_range``,
    or, where agents park, past the finishing line (whose slot is whose depends on all of
    those); and not arrived where arrived agents leave the tube. The cores share one
    flight."""
    rows, n = fresh.shape
    if n == 0:
        return np.zeros((rows, 0), bool)
    d = np.hypot(position[:, :, 0] - own_positions[:, 0, None],
                 position[:, :, 1] - own_positions[:, 1, None])
    tracker = cores[0].tracker
    anonymous = tracker.anonymous
    mask = fresh.copy()
    if not anonymous.all():
        column = {key: c for c, key in enumerate(tracker.keys) if key is not None}
        for a, core in enumerate(cores):
            if core.own_key in column:
                mask[a, column[core.own_key]] = False
    if anonymous.any():
        masked = np.where(anonymous[None] & fresh, d, np.inf)
        nearest = np.argmin(masked, axis=1)
        mine = masked[np.arange(rows), nearest] < np.array([c.safety_radius for c in cores])
        mask[np.flatnonzero(mine), nearest[mine]] = False
    near = d <= np.array([c.track_range for c in cores])[:, None]
    first = cores[0]
    flat = position.reshape(-1, 2)
    if first.flight.parks:  # agents that park stay everyone's neighbours
        near |= first.flight.parking.parkers(flat).reshape(rows, n)
    else:
        eps_0 = first.law.arrival_tolerance
        near &= (first.law.tube.locate(flat, eps_0) <= first.law.tube.n_quads).reshape(rows, n)
    return mask & near


def step_cores(cores: list[AgentCore], now) -> list[Step]:
    """One control step of several agents at ``now`` [s] (one instant, or one per agent:
    agents of a batch run stepped between two pose deliveries): each its failsafes, then
    one law call and one guard call for all that fly with the same tube, law and tracker
    (their rows: each agent's own estimate, then its neighbours, carried to its own
    instant), then each its Step. Every agent gets exactly what it gets stepped alone."""
    times = per_row(now, len(cores))
    results: list = [core._begin(float(t)) for core, t in zip(cores, times, strict=True)]
    batches: dict = {}
    for k, result in enumerate(results):
        if isinstance(result, _Plan):
            core = result.core
            batches.setdefault((id(core.flight), id(core.guard), id(core.tracker)),
                               []).append(k)
    for ks in batches.values():
        # Each row planned for the moment its vehicle will act: its own estimate and the
        # neighbours' carried there (command_latency after the step).
        acting = times[ks] + np.array([results[k].core.settings.command_latency for k in ks])
        for k, step in zip(ks, _fly([results[k] for k in ks], acting), strict=True):
            results[k] = step
    return [core._end(result, float(t))
            for core, result, t in zip(cores, results, times, strict=True)]


def _instants(times: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray]:
    """The distinct ``(instant, neighbour speed)`` of the rows, as ``(instants, speeds,
    each row's among them)`` (``np.unique``, without its sort where every agent has one
    neighbour speed and the times come in order: one instant for a host, a batch run's
    steps in the order they were taken)."""
    if len(times) < 2 or ((speeds[1:] == speeds[0]).all() and
                          (times[1:] >= times[:-1]).all()):
        change = np.concatenate([[True], times[1:] != times[:-1]])
        return times[change], speeds[change], np.cumsum(change) - 1
    pairs, block = np.unique(np.column_stack([times, speeds]), axis=0, return_inverse=True)
    return pairs[:, 0].copy(), pairs[:, 1].copy(), block.reshape(-1)


def _fly(plans: list[_Plan], times: np.ndarray) -> list[Step]:
    """The law and the guard for plans that share a flight, a guard and a tracker, each at
    its instant ``times[a]``: the agents' own rows, then the tracks they see (a track seen
    at two instants is two rows)."""
    first = plans[0].core
    flight, guard = first.flight, first.guard
    # The tracks at each distinct instant (and neighbour speed, for late tracks); each
    # row's at its own.
    instants, stale, block = _instants(times, np.array([p.core.neighbour_speed
                                                        for p in plans]))
    views = first.tracker.views(instants, stale)
    rows, n = len(plans), views.fresh.shape[1]
    own_positions = np.array([p.own.position for p in plans])
    masks = neighbour_masks([p.core for p in plans], own_positions, views.position[block],
                            views.fresh[block])
    pair_i, column = np.nonzero(masks)
    # A track seen at one instant is one row whoever sees it; seen at two, two rows.
    flat = block[pair_i] * n + column
    used = np.zeros(len(instants) * n, bool)
    used[flat] = True
    seen = np.flatnonzero(used)
    pair_j = rows - 1 + np.cumsum(used)[flat]
    lead = np.vstack([np.array([p.own.lead for p in plans]), views.lead.reshape(-1, 2)[seen]])
    current = np.vstack([own_positions, views.position.reshape(-1, 2)[seen]])
    uncertainty = np.concatenate([[p.own.uncertainty for p in plans],
                                  views.uncertainty.reshape(-1)[seen]])
    arrived = np.zeros(len(lead), bool)
    arrived[:rows] = [p.core.arrived for p in plans]
    speeds = np.array([p.speed for p in plans])
    bias = _detours(plans, times, lead, pair_i, pair_j, flight.law.takes_bias)
    if flight.law.neighbour_lists:
        planned = flight.commands(lead, speeds, rows=rows, arrived=arrived,
                                  dt=first.control_period, candidates=(pair_i, pair_j),
                                  bias=bias)
        nominal, slots = planned.velocity, planned.slot
    else:  # a law with state or its own neighbour search: one agent at a time
        nominal, slots = np.zeros((rows, 2)), np.full(rows, -1, np.int64)
        # Laws that use velocities (ORCA) get the estimates, and the period as their step.
        velocities = np.vstack([np.array([p.own.velocity for p in plans]),
                                views.velocity[seen % n]])
        for a in range(rows):
            view = np.concatenate([[a], pair_j[pair_i == a]])
            one = flight.commands(lead[view], speeds[a:a + 1], rows=1,
                                  arrived=arrived[view], velocities=velocities[view],
                                  dt=plans[a].core.control_period)
            nominal[a], slots[a] = one.velocity[0], one.slot[0]
    velocity = nominal
    guarded = np.array([p.core.settings.guard for p in plans])
    horizons = [0.0] * rows
    if guarded.any():
        horizon = np.array([p.core.guard_horizon for p in plans])
        safe = guard.apply(nominal, lead, current, horizon,
                           inside=np.array([p.inside for p in plans]),
                           uncertainty=uncertainty, candidates=(pair_i, pair_j))
        velocity = np.where(guarded[:, None], safe, nominal)
        horizons = np.where(guarded, horizon, 0.0).tolist()
    gaps = smallest_gaps(rows, first.safety_radius, lead, current, uncertainty, pair_i,
                         pair_j).tolist() \
        if any(p.core.reports_gap for p in plans) else [math.nan] * rows
    steps = []
    counts = masks.sum(axis=1).tolist()
    for a, plan in enumerate(plans):
        plan.info.update(neighbours=counts[a], estimate=plan.own.position,
                         uncertainty=plan.own.uncertainty, horizon=horizons[a], gap=gaps[a])
        steps.append(plan.core._finish(plan, velocity[a], nominal[a], int(slots[a])))
    return steps


def _detours(plans: list[_Plan], times: np.ndarray, lead: np.ndarray, pair_i: np.ndarray,
             pair_j: np.ndarray, steer: bool) -> np.ndarray | None:
    """Which plans are held up (``vtube_agent.detour``), noted in their status, and (where
    the law takes a bias, ``steer``) their detours ``(rows, 2)`` [m/s]; None where none
    is. An agent is judged on its own planned position (row ``a`` of ``lead``) at its
    acting instant, only while it flies the tube, and only with a neighbour within
    ``2 (r_a + r_s)`` of it."""
    rows = len(plans)
    bias = None
    progress = None
    budget = PLANS_PER_STEP  # ways this step may plan, in the plans' order
    for a, plan in enumerate(plans):
        core = plan.core
        if core.held.window <= 0.0 or core.arrived or not plan.inside:
            core.held.clear()
            continue
        if progress is None:
            progress = core.law.tube.progress(lead[:rows])
        since = core.held.observe(float(times[a]), float(progress[a]))
        others = lead[pair_j[pair_i == a]]
        # Held up by others: one of them near (a vehicle that does not follow its commands
        # makes no progress either, but nobody holds it up).
        if since is None or not len(others) or np.hypot(*(others - lead[a]).T).min() > \
                2.0 * (core.avoidance_radius + core.safety_radius):
            continue
        side = "none"
        if steer:
            held, tube = core.held, core.law.tube
            if held.plan_due(float(times[a])) and budget > 0:
                budget -= 1
                held.planned = float(times[a])
                held.way = way_round(lead[a], others, tube, core.safety_radius,
                                     core.avoidance_radius, core.track_range)
            if held.planned == -math.inf:  # its turn to plan has not come yet
                side = "planning"
            else:
                velocity, side = detour(lead[a], others, tube, core.safety_radius,
                                        core.avoidance_radius, plan.speed,
                                        core.law.pair_gain, held.way)
                if bias is None:
                    bias = np.zeros((rows, 2))
                bias[a] = velocity
        plan.level = max(plan.level, WARN)
        note = held_up_note(core.held, float(times[a]), side, len(others))
        plan.message = f"{plan.message}; {note}"
        plan.state = "held_up"
    return bias


def warm_up(law: str = "modified", law_settings: dict | None = None) -> None:
    """Run every compiled function of a flying step once (numba compiles, or loads from its
    cache, on first call: seconds, which must not happen mid-flight). A node calls this
    before it flies; the launcher before it starts the agents, so their cache is filled."""
    tube = Tube([[0.0, 3.0], [20.0, 3.0]], [[0.0, -3.0], [20.0, -3.0]])
    area = make_exit_area(tube, [[20.0, 3.0], [20.0, -3.0], [26.0, -3.0], [26.0, 3.0]],
                          safety_radius=0.3, avoidance_radius=0.6)
    for x in (2.0, 20.5):  # in the tube, and parking past the finishing line
        core = AgentCore("warm_up", 1.0, 0.3, 0.6, AgentSettings(response_time=0.1), law,
                         law_settings)
        core.set_tube(tube, area)
        for k in range(6):
            t = 0.01 * k
            core.on_own_pose([x + 0.01 * k, 0.0], 0.0, tube.frame_id, 0.0, t)
            core.on_pose_frame([[x + 0.01 * k, 0.0], [x + 0.7, 0.1], [x, 0.7]],
                               tube.frame_id, 0.0, t)
            core.on_neighbour_pose("/warm_up/pose", [x + 1.0, -0.6], tube.frame_id, 0.0, t)
            core.step(t)
