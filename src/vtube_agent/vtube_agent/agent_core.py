"""One agent's cached inputs, estimates, failsafes and control step, without ROS.

Room: layer 1 logic behind the agent node (and the batch simulator's real-loop agents). The
node's neighbour source and callbacks hand decoded inputs to :class:`AgentCore` with their
receive time and measured age; its control job calls :meth:`AgentCore.step`. Keeping this
free of rclpy makes every failsafe testable with plain numbers.

A step: estimate the own state now and every neighbour's (``vtube_agent.estimation``),
locate the own position, apply the failsafes, run the law on the **lead points**
(``p + T v``, the single integrators the paper's guarantee is for), guard the command for
one control period (``vtube_agent.guard``), and remember it (the own model needs every
command sent).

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

from vtube_agent.estimation import NeighbourTracker, OwnModel
from vtube_agent.flight import LAND, Flight
from vtube_agent.guard import Guard
from vtube_agent.laws import Law, law_class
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
#: command is held that long.
PERIOD_QUANTILE, PERIOD_WINDOW = 99.0, 250


@dataclass
class Step:
    """Result of one control step.

    Attributes:
        velocity: Command in the tube frame ``(2,)`` [m/s].
        output: What to publish: ``velocity`` (world) or the body-frame, scaled command.
        level: ``OK``, ``WARN`` or ``ERROR``.
        message: Human-readable state.
        state: One word: ``flying``, ``hovering``, ``arrived`` (flying on), ``parking``,
            ``parked``, ``landed``, ``waiting``, ``holding``, ``error``.
        pose_age: Age of the newest believed own pose [s], None without one.
        neighbours: Neighbours used.
        quadrangle: Quadrangle the agent is in (1..N, N+1 after arrival), 0 if unknown.
        guarded: How much the guard took off the law's command [m/s].
        land: Ask the vehicle to land now (once, when a ``land`` agent has parked).
        slot: The parking slot ``(2,)`` [m] while parking or parked, else None.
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
    """

    def __init__(self, name: str, max_speed: float, safety_radius: float,
                 avoidance_radius: float, settings: AgentSettings | None = None,
                 law: str = "modified", law_settings: dict | None = None,
                 control_period: float = 0.02):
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
        self.landed = False
        s = self.settings
        self.own = OwnModel(s.response_time, s.jump_threshold, s.jump_confirm,
                            s.command_timeout, s.pose_timeout)
        self.track_range = TRACK_RANGE * (self.avoidance_radius + self.safety_radius)
        self.tracker = NeighbourTracker(gate=min(s.jump_threshold, self.safety_radius),
                                        timeout=s.neighbour_timeout,
                                        response_time=s.response_time)
        self.guard: Guard | None = None
        self.frame_id: str | None = None
        self.yaw = 0.0
        self.arrived = False
        self.rejected = 0
        # Notes (text, time) that keep the status at WARN for REJECT_MEMORY.
        self.last_reject: tuple[str | None, float] = (None, -math.inf)
        self.clock_note: tuple[str | None, float] = (None, -math.inf)
        self.jump_note: tuple[str | None, float] = (None, -math.inf)
        self.tube_refusal: str | None = None
        # Operator gates: the swarm command and when it came, the last heartbeat.
        self.command = GO if self.settings.autostart else None
        self.command_at: float | None = None  # autostart: the first step
        self.heartbeat_at = -math.inf
        self.last_age = math.nan  # measured age of the newest own pose at arrival [s]
        self._step_times: deque[float] = deque(maxlen=PERIOD_WINDOW + 1)
        self.horizon = self.control_period
        self.steps = 0

    # --------------------------------------------------------------------- inputs
    @property
    def tube(self) -> Tube | None:
        return None if self.law is None else self.law.tube

    def set_tube(self, tube: Tube, exit_area: ExitArea | None = None) -> bool:
        """Use a new tube (and its exit area, or None) from now on (a live update), unless
        the agent's radii do not fit it: then it is refused, the last good tube stays, and
        :attr:`tube_refusal` says why. Returns whether it was taken. An agent told to
        ``park`` or ``land`` waits while it has no exit area."""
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
        self.guard = Guard(boundary_segments(tube, exit_area), self.safety_radius)
        return True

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
        if not np.all(np.isfinite(position)):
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

    def _own_at(self, capture: float) -> np.ndarray | None:
        return self.own.position_at(capture) if self.own.has_pose else None

    def on_pose_frame(self, positions, frame_id: str, age: float, received: float) -> None:
        """Every agent's position ``(K, 2)`` [m] in one anonymous frame (a ``PoseArray``);
        non-finite entries are dropped, the entry within ``r_s`` of the own predicted
        position is the agent itself."""
        positions = np.asarray(positions, dtype=float).reshape(-1, 2)
        if not np.isfinite(positions).all():
            bad = int((~np.isfinite(positions).all(axis=1)).sum())
            self.reject(f"pose array: {bad} non-finite entries", received)
        if self.frame_id is not None and frame_id and frame_id != self.frame_id:
            self.reject(f"pose array: frame {frame_id!r} is not the tube frame "
                        f"{self.frame_id!r}", received)
            return
        capture = self._capture_time(age, received)
        own = self._own_at(capture)
        if own is None:
            return  # which entry is the agent itself is not known before its own pose
        reach = self.track_range
        if self.flight is not None and self.flight.parks:
            # Whose slot is whose depends on every agent past the finishing line: track
            # those whatever their distance, and the others within reach.
            near = np.hypot(*(positions - own).T) <= reach
            positions = positions[near | self.flight.parking.past_finish(positions)]
            reach = math.inf
        self.tracker.observe_frame(capture, positions, exclude=own,
                                   exclude_radius=self.safety_radius, reach=reach)

    def on_neighbour_pose(self, key: str, position, frame_id: str, age: float,
                          received: float) -> None:
        """One neighbour's position from its own topic ``key``."""
        p = self._usable(position, frame_id, received, key)
        if p is not None and not self.tracker.observe_keyed(
                key, self._capture_time(age, received), p):
            self.jump_note = (f"{key} jumped by more than {self.tracker.gate:g} m: its track "
                              f"starts over", received)

    # ------------------------------------------------------------------------ step
    def _hover(self, level: int, message: str, state: str = "hovering", **kw) -> Step:
        zero = np.zeros(2)
        return Step(zero, zero.copy(), level, message, state, **kw)

    def step(self, now: float) -> Step:
        """The command for this instant ``now`` [s, the receive clock]; it is remembered as
        sent (the own model integrates it)."""
        self._step_times.append(now)
        self.steps += 1
        if self.steps % 10 == 0:
            gaps = np.diff(self._step_times)
            self.horizon = max(self.control_period,
                               float(np.percentile(gaps, PERIOD_QUANTILE)))
        result = self._step(now)
        notes = [text for text, at in (self.last_reject, self.clock_note, self.jump_note)
                 if text is not None and now - at <= REJECT_MEMORY]
        if self.tube_refusal:
            notes.append(self.tube_refusal)
        if notes:
            result.level = max(result.level, WARN)
            result.message = "; ".join([result.message, *notes])
        self.own.command(now, self._world(result.output))
        return result

    def _step(self, now: float) -> Step:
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
        law, tube, flight = self.law, self.law.tube, self.flight
        own = self.own.estimate(now)
        others = self.tracker.estimates(now)
        eps_0 = getattr(law.settings, "eps_0", 0.0)
        q, violation = tube.locate_with_violation(own.position, eps_0)
        q, violation = int(q[0]), float(violation[0])
        self.arrived = self.arrived or q > tube.n_quads
        if flight.parks:  # arrived agents stay everyone's neighbours
            gone = np.zeros(len(others), bool)
        else:
            gone = tube.locate(others.position, eps_0) > tube.n_quads if len(others) else \
                np.zeros(0, bool)
        info = {"pose_age": age, "neighbours": int((~gone).sum()), "quadrangle": q}
        if self.own.suspect_since is not None:
            note = (f"own pose suspect for {now - self.own.suspect_since:.2f} s "
                    f"({self.own.residual:.2f} m from its prediction, more than "
                    f"{s.jump_threshold:g} m): flying on the model")
        else:
            note = ""
        if self.arrived and not flight.parks:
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
        lead = np.vstack([own.lead[None], others.lead[~gone]])
        current = np.vstack([own.position[None], others.position[~gone]])
        arrived = np.zeros(len(lead), bool)
        arrived[0] = self.arrived
        planned = flight.commands(lead, [self.max_speed], rows=1, arrived=arrived)
        nominal = planned.velocity
        velocity = nominal[0]
        guarded = 0.0
        if s.guard:
            uncertainty = np.concatenate([[own.uncertainty], others.uncertainty[~gone]])
            velocity = self.guard.apply(nominal, lead, current,
                                        max(self.horizon, s.command_timeout),
                                        inside=np.array([inside]),
                                        uncertainty=uncertainty)[0]
            guarded = float(np.hypot(*(nominal[0] - velocity)))
        if note:
            level, message = max(level, WARN), f"{message}; {note}"
        info["guarded"] = guarded
        slot = int(planned.slot[0])
        if self.arrived and slot >= 0:
            return self._parking(velocity, own, slot, level, message, info)
        if self.arrived and flight.parks:
            # More agents past the finishing line than the exit area has slots (the area
            # was made for fewer): stay, rather than fly on into whatever lies beyond.
            return self._hover(WARN, f"hovering: no free slot in the exit area "
                                     f"({len(flight.parking.slots)} slots, all taken)",
                               "hovering", **info)
        return self._flying(velocity, level, message, "flying", info)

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
