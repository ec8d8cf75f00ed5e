"""One agent's cached inputs, estimates, failsafes and gates, without ROS.

Room: layer 1 logic behind the agent node (and the batch simulator's real-loop agents). The
node's callbacks hand decoded inputs to :class:`AgentCore` with their receive time and
measured age; its host (``vtube_agent.hosting``) steps it: :meth:`AgentCore.begin` runs
its checks, the host runs the law and the guard for all its agents that fly, and
:meth:`AgentCore.finish` and :meth:`AgentCore.end` make the agent's :class:`Step`.
Keeping this free of rclpy makes every failsafe testable with plain numbers.

The checks, in order (each a final Step, or pass; ``vtube_agent.status`` has their
reasons):

* no tube yet, or no own pose yet: hover (zero command); landed: stay;
* parking or landing told, but no exit area yet: wait;
* the operator's gates (``/vtube/command``, ``/vtube/heartbeat``): with ``autostart``
  false the agent hovers, "waiting for go", until ``go``; ``hold`` makes it hover where it
  is until the next ``go``; with ``heartbeat_timeout`` set it holds while the operator's
  heartbeat is silent for longer than that; after ``go`` it waits ``start_delay``;
* the own pose older than ``pose_timeout``: hover;
* arrived where agents fly on: leave the tube along its last normal, then hover;
* own position outside the tube: behind the start line between the legs, or beyond a leg
  by at most ``recover_distance``: fly back in (the keeping term points inwards); farther:
  hover, error.

Otherwise it flies the law (a :class:`Plan`), noting a suspect own pose (far from its
prediction, not believed until it stays put) and an overloaded host (slowed, see
``vtube_agent.loop_timing``). Inputs it cannot use are noted for ``REJECT_MEMORY``: a
non-finite pose, one in another frame than the tube's, stamps in the future or implausibly
old (clocks not synchronised: timed by arrival with ``latency_bound`` instead); a tube
the agent's radii do not fit (Theorem 2 (iii)) is refused, the last good one kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from vtube_agent.detour import HeldUp
from vtube_agent.flight import LAND, Flight
from vtube_agent.guard import Guard
from vtube_agent.laws import Law, law_class
from vtube_agent.loop_timing import LoopTiming
from vtube_agent.own_model import OwnEstimate, OwnModel
from vtube_agent.parking import Parking
from vtube_agent.status import ERROR, OK, WARN, Note, Reason, Step
from vtube_agent.tracker import NeighbourTracker
from vtube_msgs_py.exit_area import REST_SPEED, ExitArea, airspace_distance, boundary_segments
from vtube_msgs_py.scenario import Scenario
from vtube_msgs_py.settings import AgentSettings
from vtube_msgs_py.topics import GO, HOLD
from vtube_msgs_py.tube import Tube, TubeError

#: How long a rejected input keeps the status at WARN [s].
REJECT_MEMORY = 2.0
#: Pose stamps more than this ahead of the receive clock mean unsynchronised clocks [s].
CLOCK_TOLERANCE = 0.05
#: Neighbours farther than this many ``r_a + r_s`` from the agent are not tracked.
TRACK_RANGE = 4.0
#: The most laws, flights and guards a host keeps for the tubes its agents flew (a live
#: tube server may send many); past it the host builds them again.
SHARED_LIMIT = 64


def _exit_key(exit_area: ExitArea | None):
    if exit_area is None:
        return None
    return (exit_area.polygon.tobytes(), exit_area.slots.tobytes())


class Flying(NamedTuple):
    """What an agent flies a tube with: its law, its flight (the law, then parking), its
    guard, and why it must wait (told to park or land, but no exit area yet), or None.
    Shared by the agents of a host that fly the same tube."""

    law: Law
    flight: Flight
    guard: Guard
    exit_missing: str | None


@dataclass
class Plan:
    """An agent's step between its checks and its law: who, its own estimate now, whether
    it is inside the airspace, its speed limit [m/s], the status so far (level, reason,
    facts, notes, state) and the Step's other fields."""

    core: AgentCore
    flying: Flying
    own: OwnEstimate
    inside: bool
    speed: float
    level: int
    reason: Reason
    facts: dict
    info: dict
    notes: list[Note] = field(default_factory=list)
    state: str = "flying"

    def note(self, reason: Reason, facts: dict, state: str | None = None) -> None:
        """Add a note (the level rises to WARN), and a new state if given."""
        self.level = max(self.level, WARN)
        self.notes.append((reason, facts))
        if state is not None:
            self.state = state


class AgentCore:
    """Cached inputs, checks and notes of one agent.

    Args:
        name: Agent name.
        max_speed: ``v_m,i`` [m/s].
        safety_radius: ``r_s`` [m].
        avoidance_radius: ``r_a`` [m].
        settings: What the agent is told besides its law.
        law: Control law name.
        law_settings: The law's settings: a mapping (a scenario's ``controller``), or
            the law's ``Settings`` as they are.
        control_period: Nominal time between two steps [s]; the guard's horizon is this or
            the measured periods' 99th percentile, whichever is longer.
        own_key: The key of its own pose among keyed neighbour poses (its pose topic),
            which is never a neighbour.
    """

    def __init__(self, name: str, max_speed: float, safety_radius: float,
                 avoidance_radius: float, settings: AgentSettings | None = None,
                 law: str = "modified", law_settings=None,
                 control_period: float = 0.02, own_key: str | None = None):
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
        self.law_settings = law_settings if isinstance(law_settings, self.law_class.Settings) \
            else self.law_class.Settings.from_mapping(law_settings or {}, "controller")
        self.control_period = float(control_period)
        self.flying: Flying | None = None  # what it flies its tube with, once it has one
        s = self.settings
        self.track_range = TRACK_RANGE * (self.avoidance_radius + self.safety_radius)
        #: The fastest a late neighbour may fly [m/s] (``neighbour_speed``, else ``v_m``).
        self.neighbour_speed = self.max_speed if s.neighbour_speed is None else \
            float(s.neighbour_speed)
        #: Whether its steps report the smallest gap the guard saw (``Step.gap``; a few
        #: numpy calls per step, for a flight log: ``vtube_agent.flight_log``).
        self.reports_gap = False
        self.own_key = own_key
        #: What it flies each tube with (a :class:`Flying` by tube), shared with the agents
        #: of its host (``AgentGroup``, stateless laws only): alone, its own.
        self.shared: dict = {}
        self.tube_key: tuple | None = None  # the tube it flies, as ``shared`` keys it
        self.frame_id: str | None = None
        self.tube_refusal: Note | None = None
        # Operator gates: the swarm command and when it came, the last heartbeat.
        self.command = GO if self.settings.autostart else None
        self.command_at: float | None = None  # autostart: the first step
        self.heartbeat_at = -math.inf
        # The checks of a step before the law, in order (see the module docstring).
        self._checks = (self._has_inputs, self._gate, self._pose_fresh)
        self.reset_flight()

    @classmethod
    def of_scenario(cls, scenario: Scenario, index: int, control_period: float = 0.02,
                    law: Law | None = None) -> AgentCore:
        """Agent ``index`` of a scenario as its node is told it (its name, speed, the
        radii, the agents' settings and the law), stepping every ``control_period`` [s]:
        the batch simulator's agents and the launcher's checks are made by this. ``law``:
        a law already built for the run, whose name and settings it takes as they are
        (default: the scenario's ``law`` and ``controller``)."""
        name, settings = (scenario.law, scenario.controller) if law is None else \
            (law.name, law.settings)
        return cls(scenario.names[index], float(scenario.max_speeds[index]),
                   scenario.safety_radius, scenario.avoidance_radius, scenario.agent,
                   name, settings, control_period)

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
        # Notes ((reason, facts), time) that keep the status at WARN for REJECT_MEMORY.
        self.last_reject: tuple[Note | None, float] = (None, -math.inf)
        self.clock_note: tuple[Note | None, float] = (None, -math.inf)
        self.jump_note: tuple[Note | None, float] = (None, -math.inf)
        self.last_age = math.nan  # measured age of the newest own pose at arrival [s]
        self.timing = LoopTiming(self.control_period)
        self.held = HeldUp(s.held_up_after, self.safety_radius)

    # --------------------------------------------------------------------- inputs
    @property
    def tube(self) -> Tube | None:
        """The tube it flies, None before its first."""
        return None if self.flying is None else self.flying.law.tube

    @property
    def flight(self) -> Flight | None:
        """Its flight (the law, then parking), None before its first tube."""
        return None if self.flying is None else self.flying.flight

    def set_tube(self, tube: Tube, exit_area: ExitArea | None = None) -> bool:
        """Use a new tube (and its exit area, or None) from now on (a live update), unless
        the agent's radii do not fit it: then it is refused, the last good tube stays, and
        :attr:`tube_refusal` says why. Returns whether it was taken. An agent told to
        ``park`` or ``land`` waits while it has no exit area."""
        key = None
        if self.law_class.neighbour_lists:
            # Agents of one host that fly the same tube share one law, flight and guard,
            # and are stepped in one call (``AgentGroup.step``).
            key = (self.law_class, tube, self.safety_radius, self.avoidance_radius,
                   self.law_settings, self.settings.on_arrival, _exit_key(exit_area))
            if key in self.shared:
                self.flying = self.shared[key]
                self.frame_id, self.tube_refusal, self.tube_key = tube.frame_id, None, key
                return True
        try:
            law = self.law_class(tube, self.safety_radius, self.avoidance_radius,
                                 self.law_settings)
        except TubeError as exc:
            self.tube_refusal = (Reason.TUBE_REFUSED, {"r_s": self.safety_radius,
                                                       "r_a": self.avoidance_radius,
                                                       "error": str(exc)})
            return False
        exit_missing = None
        try:
            flight = Flight(law, exit_area, self.settings.on_arrival)
        except ValueError as exc:
            flight = Flight(law, None, "fly_on")
            exit_missing = str(exc)
        guard = Guard(boundary_segments(tube, exit_area), self.safety_radius,
                      split=law.guard_split())
        self.flying = Flying(law, flight, guard, exit_missing)
        self.frame_id, self.tube_refusal, self.tube_key = tube.frame_id, None, key
        self._keep()
        return True

    def join(self, shared: dict) -> None:
        """Share laws, flights and guards with a host (``AgentGroup``) from now on: its
        ``shared``, and, for the tube it already flies, the host's objects if it has them."""
        self.shared = shared
        if self.tube_key is not None and self.tube_key in shared:
            self.flying = shared[self.tube_key]
        else:
            self._keep()

    def _keep(self) -> None:
        """Keep this tube's law, flight and guard in ``shared`` for the host's agents."""
        if self.tube_key is not None:
            if len(self.shared) >= SHARED_LIMIT:
                self.shared.clear()
            self.shared[self.tube_key] = self.flying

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

    def reject(self, what: str, now: float) -> None:
        """Count an input that could not be used, ``what`` it was and why (noted in the
        status for ``REJECT_MEMORY``)."""
        self.rejected += 1
        self.last_reject = ((Reason.IGNORED_INPUT, {"what": what}), now)

    def note_track_jump(self, key: str, gate: float, now: float) -> None:
        """The body of topic ``key`` jumped by more than ``gate`` [m]: its track starts
        over (noted for ``REJECT_MEMORY``)."""
        self.jump_note = ((Reason.TRACK_JUMP, {"key": key, "gate": gate}), now)

    def capture_time(self, age: float, received: float) -> float:
        """When a pose was captured, on the receive clock: its measured age (stamp against
        receive time) or the declared bound, whichever is larger; a stamp in the future or
        older than ``pose_timeout`` means the clocks disagree, and the bound is used."""
        bound = self.settings.latency_bound
        if age < -CLOCK_TOLERANCE or age > self.settings.pose_timeout:
            reason = Reason.CLOCK_AHEAD if age < 0 else Reason.CLOCK_BEHIND
            self.clock_note = ((reason, {"age": abs(age), "bound": bound}), received)
            return received - bound
        return received - max(age, bound)

    def usable(self, position, frame_id: str, now: float, what: str) -> np.ndarray | None:
        """A pose's position as an array, or None (and the input rejected) if it is not
        finite or in another frame than the tube's."""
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
        p = self.usable(position, frame_id, received, "own pose")
        if p is None:
            return
        if not math.isfinite(yaw):
            self.reject(f"own pose: non-finite yaw {yaw!r}", received)
            return
        self.last_age = age
        verdict = self.own.pose(self.capture_time(age, received), p)
        if verdict == "ok":
            self.yaw = yaw
        elif verdict == "jump":
            self.yaw = yaw
            s = self.settings
            self.jump_note = ((Reason.OWN_JUMP, {"residual": self.own.residual,
                                                 "threshold": s.jump_threshold,
                                                 "confirm": s.jump_confirm}), received)

    def tracker_settings(self) -> tuple[float, float, float, float]:
        """``(gate, neighbour_timeout, response_time, latency_bound)`` of its neighbour
        tracker: agents with the same ones share one (``vtube_agent.hosting``), whatever
        their speeds. A neighbour whose newest pose is older than the declared latency is
        uncertain by as far as it could have flown off its line since, at up to
        :attr:`neighbour_speed`, which each agent applies to the tracks it sees."""
        s = self.settings
        return (min(s.jump_threshold, self.safety_radius), s.neighbour_timeout,
                s.response_time, s.latency_bound)

    def make_tracker(self) -> NeighbourTracker:
        """A neighbour tracker with its :meth:`tracker_settings`."""
        gate, timeout, response_time, latency_bound = self.tracker_settings()
        return NeighbourTracker(gate=gate, timeout=timeout, response_time=response_time,
                                latency_bound=latency_bound, stale_speed=self.neighbour_speed)

    def frame_capture(self, frame_id: str, age: float, received: float,
                      bad: int = 0) -> float | None:
        """Check a pose frame for this agent (``bad`` non-finite entries, its frame):
        report what is wrong; its capture time on the receive clock, or None if it must
        not be used."""
        if bad:
            self.reject(f"pose array: {bad} non-finite entries", received)
        if self.frame_id is not None and frame_id and frame_id != self.frame_id:
            self.reject(f"pose array: frame {frame_id!r} is not the tube frame "
                        f"{self.frame_id!r}", received)
            return None
        return self.capture_time(age, received)

    # ------------------------------------------------------------------------ step
    def _hover(self, level: int, reason: Reason, state: str = "hovering",
               facts: dict | None = None, notes: list | None = None, **kw) -> Step:
        zero = np.zeros(2)
        return Step(zero, zero.copy(), level, reason, facts or {}, notes or [], state, **kw)

    def _flying(self, velocity, level: int, reason: Reason, facts: dict, notes: list,
                state: str, info: dict) -> Step:
        return Step(velocity, self.output(velocity), level, reason, facts, notes, state,
                    **info)

    def begin(self, now: float) -> Step | Plan:
        """First part of a step at ``now`` [s]: its checks in order (the first that does
        not pass gives the final Step), or what the law needs (a :class:`Plan`)."""
        self.timing.tick(now)
        for check in self._checks:
            if (step := check(now)) is not None:
                return step
        if self.flying is None:  # _has_inputs passed: it has a tube
            raise RuntimeError(f"{self.name}: stepped without a tube")
        return self._plan(now, self.flying)

    def _has_inputs(self, now: float) -> Step | None:
        """A tube, an own pose, not landed, and an exit area where it is needed."""
        if self.flying is None:
            return self._hover(WARN, Reason.NO_TUBE, "waiting")
        if not self.own.has_pose:
            return self._hover(WARN, Reason.NO_OWN_POSE, "waiting")
        if self.landed:
            return self._hover(OK, Reason.LANDED, "landed")
        if self.flying.exit_missing and not self.arrived:
            return self._hover(WARN, Reason.NO_EXIT_AREA, "waiting",
                               {"why": self.flying.exit_missing})
        return None

    def _gate(self, now: float) -> Step | None:
        """A hover while the operator has not let the agent fly."""
        s = self.settings
        if self.command is None:
            return self._hover(OK, Reason.WAITING_FOR_GO, "waiting")
        if self.command == HOLD:
            return self._hover(OK, Reason.TOLD_TO_HOLD, "holding")
        if s.heartbeat_timeout is not None and now - self.heartbeat_at > s.heartbeat_timeout:
            if self.heartbeat_at == -math.inf:
                return self._hover(WARN, Reason.HEARTBEAT_NEVER, "holding",
                                   {"timeout": s.heartbeat_timeout})
            return self._hover(WARN, Reason.HEARTBEAT_SILENT, "holding",
                               {"silent": now - self.heartbeat_at,
                                "timeout": s.heartbeat_timeout})
        if self.command_at is None:
            self.command_at = now
        wait = self.command_at + s.start_delay - now
        if wait > 0:
            return self._hover(OK, Reason.START_DELAY, "waiting", {"wait": wait})
        return None

    def _pose_fresh(self, now: float) -> Step | None:
        """A hover while the newest believed own pose is older than ``pose_timeout``."""
        s = self.settings
        age = now - self.own.last_capture
        if age <= s.pose_timeout:
            return None
        notes = [] if self.own.suspect_since is None else \
            [(Reason.SUSPECT_NEWER, {"threshold": s.jump_threshold,
                                     "since": now - self.own.suspect_since})]
        return self._hover(WARN, Reason.POSE_OLD, "hovering",
                           {"age": age, "timeout": s.pose_timeout}, notes, pose_age=age)

    def _plan(self, now: float, flying: Flying) -> Step | Plan:
        """Where the agent is, planned for the moment its vehicle will act on this command:
        flying on past the finishing line, hovering far outside, or a plan for the law."""
        s = self.settings
        tube, flight = flying.law.tube, flying.flight
        age = now - self.own.last_capture
        own = self.own.estimate(now + s.command_latency)
        q, violation = tube.locate_one(own.position, flying.law.arrival_tolerance)
        self.arrived = self.arrived or q > tube.n_quads
        info: dict[str, Any] = {"pose_age": age, "quadrangle": q}
        if self.arrived and not flight.parks:
            return self._fly_on(tube, own, info)
        level, reason = OK, Reason.FLYING
        facts: dict[str, Any] = {"quadrangle": q}
        exit_area = flight.exit_area if self.arrived else None
        inside = violation <= 0.0 or (exit_area is not None and bool(
            exit_area.contains(own.position[None])[0]))
        if not inside:
            if tube.in_start_extension(own.position[None])[0]:
                reason, facts = Reason.BEHIND_START, {}
            else:
                beyond = -float(airspace_distance(tube, exit_area, own.position[None])[0])
                facts = {"x": float(own.position[0]), "y": float(own.position[1]),
                         "beyond": beyond}
                if beyond > s.recover_distance:
                    return self._hover(ERROR, Reason.TOO_FAR_OUTSIDE, "error",
                                       {**facts, "limit": s.recover_distance}, **info)
                level, reason = WARN, Reason.OUTSIDE
        plan = Plan(self, flying, own, inside, self.speed_limit(), level, reason, facts, info)
        if self.own.suspect_since is not None:
            plan.note(Reason.SUSPECT, {"since": now - self.own.suspect_since,
                                       "residual": self.own.residual,
                                       "threshold": s.jump_threshold})
        if plan.speed < self.max_speed:
            plan.note(Reason.SLOWED, {"limit": plan.speed,
                                      "p90_ms": self.timing.typical * 1e3,
                                      "nominal_ms": self.control_period * 1e3})
        return plan

    def _fly_on(self, tube: Tube, own: OwnEstimate, info: dict) -> Step:
        """Arrived where agents fly on: along the last quadrangle's normal until
        ``exit_distance`` past the finishing line, then hover."""
        info["neighbours"] = 0
        t_n = tube.forward_normals[-1]
        past = float(t_n @ (own.position - tube.left[-1]))
        if past >= self.settings.exit_distance:
            return self._hover(OK, Reason.PAST_FINISH, "arrived", {"past": past}, **info)
        return self._flying(self.max_speed * t_n, OK, Reason.LEAVING, {}, [], "arrived", info)

    def finish(self, plan: Plan, velocity: np.ndarray, nominal: np.ndarray,
               slot: int) -> Step:
        """The step of a plan, given the guarded command, the law's and the slot (-1:
        none)."""
        info = plan.info
        info["guarded"] = float(np.hypot(*(nominal - velocity)))
        parking = plan.flying.flight.parking
        if parking is not None and slot >= 0:
            return self._parking(velocity, plan, parking, slot)
        if self.arrived and parking is not None:
            # More agents past the finishing line than the exit area has slots (the area
            # was made for fewer): stay, rather than fly on into whatever lies beyond.
            return self._hover(WARN, Reason.NO_FREE_SLOT, "hovering",
                               {"slots": len(parking.slots)}, plan.notes, **info)
        return self._flying(velocity, plan.level, plan.reason, plan.facts, plan.notes,
                            plan.state, info)

    def _parking(self, velocity, plan: Plan, parking: Parking, slot: int) -> Step:
        """Past the finishing line: fly to the slot; parked once near it and at rest; a
        ``land`` agent then asks its vehicle to land, once, and stays landed."""
        own, info = plan.own, plan.info
        target = parking.slots[slot]
        off = float(np.hypot(*(own.position - target)))
        info["slot"] = target.copy()
        where = {"slot": slot, "x": float(target[0]), "y": float(target[1])}
        # Parked when its estimate is, and it no longer asks to move either.
        if parking.parked(own.position[None], own.velocity[None], np.array([slot]))[0] and \
                float(np.hypot(*velocity)) <= REST_SPEED:
            if plan.flying.flight.on_arrival == LAND:
                self.landed = True
                return self._hover(plan.level, Reason.LANDING, "landed", where, plan.notes,
                                   land=True, **info)
            return self._flying(velocity, plan.level, Reason.PARKED, where, plan.notes,
                                "parked", info)
        reason, facts = plan.reason, plan.facts
        if reason is Reason.FLYING:
            reason, facts = Reason.PARKING, {**where, "off": off}
        return self._flying(velocity, plan.level, reason, facts, plan.notes, "parking", info)

    def end(self, result: Step, now: float) -> Step:
        """Last part of a step: the notes that keep the status at WARN, and the command
        remembered (the own model integrates it)."""
        notes = [note for note, at in (self.last_reject, self.clock_note, self.jump_note)
                 if note is not None and now - at <= REJECT_MEMORY]
        if self.tube_refusal:
            notes.append(self.tube_refusal)
        if notes:
            result.level = max(result.level, WARN)
            result.notes = [*result.notes, *notes]
        self.own.command(now + self.settings.command_latency, self._world(result.output))
        return result

    def sent(self, at: float) -> None:
        """The last step's command was published at ``at`` [s, the receive clock], after
        the instant it was computed for: the own model has the vehicle follow the previous
        command until then, and ``command_latency`` more. (On a saturated host an agent's
        command leaves tens of milliseconds after its tick.) The guard's horizon grows by
        how late commands recently left (``LoopTiming.publish_lag``): the vehicle holds a
        command until its failsafe (``command_timeout``) counted from when it arrived, not
        from the step."""
        self.own.sent(at + self.settings.command_latency)
        self.timing.sent(at)

    @property
    def guard_horizon(self) -> float:
        """How long the guard takes this agent's next command to act [s]
        (``LoopTiming.guard_horizon`` with the vehicle's ``command_timeout``)."""
        return self.timing.guard_horizon(self.settings.command_timeout)

    def speed_limit(self) -> float:
        """``v_m``, scaled down while this agent's process falls behind (see
        ``vtube_agent.loop_timing.OVERLOAD_SLACK``) [m/s]."""
        return self.max_speed * self.timing.speed_scale()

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


__all__ = ["CLOCK_TOLERANCE", "ERROR", "OK", "REJECT_MEMORY", "SHARED_LIMIT", "TRACK_RANGE",
           "WARN", "AgentCore", "Flying", "Plan", "Step"]
