"""One agent's cached inputs, failsafes and control step, without ROS.

Room: layer 1 logic behind the agent node. The node's callbacks hand decoded inputs to
:class:`AgentCore` with their receive time; its timer calls :meth:`AgentCore.step`. Keeping
this free of rclpy makes every failsafe testable with plain numbers.

Failsafes (each reported in the returned :class:`Step`):

* no tube yet, or the own pose missing or older than ``pose_timeout``: hover (zero command);
* a neighbour pose older than ``neighbour_timeout``: dropped;
* a non-finite pose, or one in another frame than the tube's: ignored and reported;
* own position outside the tube (and not past its finishing line): hover, error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vtube_agent.controller import ControllerParams, velocity_command
from vtube_msgs_py.tube import Tube

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels
CMD_MODES = ("world", "body")
#: How long a rejected input keeps the status at WARN [s].
REJECT_MEMORY = 2.0


@dataclass(frozen=True)
class AgentConfig:
    """Settings of one agent that are not controller gains.

    Attributes:
        name: Agent name (``/<name>/pose``, ``/<name>/cmd_vel``).
        max_speed: ``v_m,i`` [m/s].
        pose_timeout: Own pose older than this means hover [s].
        neighbour_timeout: Neighbour poses older than this are dropped [s].
        cmd_mode: ``world`` (command in the tube frame, m/s) or ``body`` (rotated into the
            body frame by the pose's yaw, times ``body_scale``, clipped to [-1, 1]).
        body_scale: Scale of ``body`` commands [1/(m/s)].
        exit_distance: After arrival, fly on along ``t_c,N`` until this far past the
            finishing line, then hover [m] (infinite: never stop, as in the paper).
    """

    name: str
    max_speed: float
    pose_timeout: float = 0.5
    neighbour_timeout: float = 0.5
    cmd_mode: str = "world"
    body_scale: float = 1.0
    exit_distance: float = math.inf

    def __post_init__(self):
        if not self.name:
            raise ValueError("name: must not be empty")
        for key in ("max_speed", "pose_timeout", "neighbour_timeout", "body_scale"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key}: must be finite and > 0, got {value!r}")
        if not self.exit_distance >= 0:
            raise ValueError(f"exit_distance: must be >= 0, got {self.exit_distance!r}")
        if self.cmd_mode not in CMD_MODES:
            raise ValueError(f"cmd_mode: must be one of {CMD_MODES}, got {self.cmd_mode!r}")


@dataclass
class Step:
    """Result of one control step.

    Attributes:
        velocity: Command in the tube frame ``(2,)`` [m/s].
        output: What to publish: ``velocity`` (world) or the body-frame, scaled command.
        level: ``OK``, ``WARN`` or ``ERROR``.
        message: Human-readable state.
        pose_stamp: Header stamp of the own pose used [s], or None when hovering for lack
            of one.
        neighbours: Neighbour positions used.
        quadrangle: Quadrangle the agent is in (1..N, N+1 after arrival), 0 if unknown.
    """

    velocity: np.ndarray
    output: np.ndarray
    level: int
    message: str
    pose_stamp: float | None = None
    neighbours: int = 0
    quadrangle: int = 0


@dataclass
class _Pose:
    position: np.ndarray
    yaw: float
    stamp: float  # header stamp [s]
    received: float  # receive time [s], monotonic


@dataclass
class AgentCore:
    """Cached inputs and the control step of one agent."""

    config: AgentConfig
    params: ControllerParams
    tube: Tube | None = None
    own: _Pose | None = None
    array: tuple | None = None  # (positions (K, 2), received)
    topics: dict = field(default_factory=dict)  # key -> (position, received)
    rejected: int = 0
    last_reject: tuple | None = None  # (reason, time)
    arrived: bool = False

    # --------------------------------------------------------------------- inputs
    def set_tube(self, tube: Tube) -> None:
        """Use a new tube from now on (a live update)."""
        self.tube = tube

    def _frame_ok(self, frame_id: str, now: float, what: str) -> bool:
        if self.tube is not None and frame_id and frame_id != self.tube.frame_id:
            self.reject(f"{what}: frame {frame_id!r} is not the tube frame "
                         f"{self.tube.frame_id!r}", now)
            return False
        return True

    def _accept(self, position, frame_id: str, now: float, what: str) -> np.ndarray | None:
        position = np.asarray(position, dtype=float)
        if not np.all(np.isfinite(position)):
            self.reject(f"{what}: non-finite position {position.tolist()}", now)
            return None
        return position if self._frame_ok(frame_id, now, what) else None

    def reject(self, reason: str, now: float) -> None:
        """Count an input that could not be used (reported in the status)."""
        self.rejected += 1
        self.last_reject = (reason, now)

    def on_own_pose(self, position, yaw: float, frame_id: str, stamp: float,
                    now: float) -> None:
        """Own pose ``(2,)`` [m], yaw [rad], header stamp [s], receive time [s]."""
        p = self._accept(position, frame_id, now, "own pose")
        if p is not None and math.isfinite(yaw):
            self.own = _Pose(p, yaw, stamp, now)
        elif p is not None:
            self.reject(f"own pose: non-finite yaw {yaw!r}", now)

    def on_pose_array(self, positions, frame_id: str, now: float) -> None:
        """Every agent's position ``(K, 2)`` [m]; non-finite entries are dropped."""
        positions = np.asarray(positions, dtype=float).reshape(-1, 2)
        finite = np.all(np.isfinite(positions), axis=1)
        if not finite.all():
            self.reject(f"pose array: {int((~finite).sum())} non-finite entries", now)
        if self._frame_ok(frame_id, now, "pose array"):
            self.array = (positions[finite], now)

    def on_neighbour_pose(self, key: str, position, frame_id: str, now: float) -> None:
        """One neighbour's position from its own topic ``key``."""
        p = self._accept(position, frame_id, now, key)
        if p is not None:
            self.topics[key] = (p, now)

    # ------------------------------------------------------------------------ step
    def neighbours(self, now: float) -> np.ndarray:
        """Fresh neighbour positions ``(K, 2)``; the array entry within ``r_s`` of the own
        position is the agent itself and is left out."""
        found = []
        timeout = self.config.neighbour_timeout
        if self.array is not None and now - self.array[1] <= timeout:
            positions = self.array[0]
            if self.own is not None and len(positions):
                d = np.linalg.norm(positions - self.own.position, axis=1)
                i = int(np.argmin(d))
                if d[i] < self.params.safety_radius:
                    positions = np.delete(positions, i, axis=0)
            found.append(positions)
        fresh = [p for p, t in self.topics.values() if now - t <= timeout]
        if fresh:
            found.append(np.array(fresh))
        return np.vstack(found) if found else np.zeros((0, 2))

    def _hover(self, level: int, message: str, **kw) -> Step:
        zero = np.zeros(2)
        return Step(zero, zero.copy(), level, message, **kw)

    def step(self, now: float) -> Step:
        """The command for this instant ``now`` [s, same clock as the receive times]."""
        result = self._step(now)
        if self.last_reject is not None and now - self.last_reject[1] <= REJECT_MEMORY:
            result.level = max(result.level, WARN)
            result.message = f"{result.message}; ignored input: {self.last_reject[0]}"
        return result

    def _step(self, now: float) -> Step:
        if self.tube is None:
            return self._hover(WARN, "hovering: no tube received yet")
        if self.own is None:
            return self._hover(WARN, "hovering: no own pose received yet")
        age = now - self.own.received
        if age > self.config.pose_timeout:
            return self._hover(WARN, f"hovering: own pose is {age:.3f} s old "
                                     f"(pose_timeout {self.config.pose_timeout:g} s)")
        tube, p = self.tube, self.own.position
        q = int(tube.locate(p[None], self.params.eps_0)[0])
        self.arrived = self.arrived or q > tube.n_quads
        others = self.neighbours(now)
        info = {"pose_stamp": self.own.stamp, "neighbours": len(others), "quadrangle": q}
        if self.arrived:
            t_n = tube.forward_normals[-1]
            past = float(t_n @ (p - tube.left[-1]))
            if past >= self.config.exit_distance:
                return self._hover(OK, f"arrived: hovering {past:.2f} m past the finishing "
                                       f"line", **info)
            velocity = self.config.max_speed * t_n
            message = "arrived: leaving the tube along t_c,N"
        elif not tube.contains(p[None])[0]:
            clearance = float(tube.boundary_distance(p[None])[0])
            return self._hover(ERROR, f"hovering: outside the tube at ({p[0]:.3f}, {p[1]:.3f}),"
                                      f" {-clearance:.3f} m beyond its boundary", **info)
        else:
            velocity = velocity_command(tube, self.params, p, self.config.max_speed, others)
            message = f"flying in quadrangle {q}"
        return Step(velocity, self.output(velocity), OK, message, **info)

    def output(self, velocity: np.ndarray) -> np.ndarray:
        """The command to publish for a tube-frame velocity, per ``cmd_mode``."""
        if self.config.cmd_mode == "world":
            return np.asarray(velocity, dtype=float).copy()
        c, s = math.cos(self.own.yaw), math.sin(self.own.yaw)
        body = np.array([c * velocity[0] + s * velocity[1], -s * velocity[0] + c * velocity[1]])
        return np.clip(body * self.config.body_scale, -1.0, 1.0)
