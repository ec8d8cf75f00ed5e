"""What an agent believes about its own vehicle, from late, noisy and sometimes missing
poses (pure maths, no ROS).

Room: layer 1, what the agents believe. :class:`OwnModel`: the agent knows every command it
sent, so it knows its own velocity through the lag model (``vtube_agent.vehicle_model``)
and its displacement since any pose was captured. Its position now is the recent poses'
mean offset from the model's displacement, carried to now; a pose far from that
prediction is suspect (a swapped body, a glitch) and is not believed until it has stayed
put for ``jump_confirm`` seconds. (The model only carries poses over the latency and
smooths their noise: a vehicle that does not follow its commands is tracked by its poses
within ``OWN_WINDOW``.)

All times are the agent's own clock [s]; positions ``(2,)`` [m], tube frame.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from vtube_agent.vehicle_model import UNCERTAINTY_SIGMAS, lag_xy

#: Own poses whose offsets are averaged [s].
OWN_WINDOW = 0.1
#: How long the command log reaches back [s] (must cover the oldest pose still used).
COMMAND_MEMORY = 5.0


@dataclass
class OwnEstimate:
    """The agent's own state now.

    Attributes:
        position: ``(2,)`` [m].
        velocity: ``(2,)`` [m/s] (from the model of its own commands).
        lead: ``position + T velocity`` [m].
        uncertainty: [m] (from the poses' scatter).
        age: Time since the newest believed pose was captured [s].
    """

    position: np.ndarray
    velocity: np.ndarray
    lead: np.ndarray
    uncertainty: float
    age: float


class OwnModel:
    """Own commands through the lag model, corrected by own poses.

    Args:
        response_time: ``T`` told to the agent [s].
        jump_threshold: A pose farther than this from the prediction is suspect [m].
        jump_confirm: A suspect pose that stays put this long is believed [s].
        command_timeout: The vehicle stops following a command this old (its failsafe), and
            so does the model [s].
        pose_timeout: A pose after a gap longer than this is believed as it is: there is no
            recent pose to doubt it against [s].
    """

    def __init__(self, response_time: float, jump_threshold: float, jump_confirm: float,
                 command_timeout: float = math.inf, pose_timeout: float = math.inf):
        self.response_time = float(response_time)
        self.jump_threshold = float(jump_threshold)
        self.jump_confirm = float(jump_confirm)
        self.command_timeout = float(command_timeout)
        self.pose_timeout = float(pose_timeout)
        # Command segments: start time, then (Phi_x, Phi_y, v_x, v_y, u_x, u_y) there, on
        # plain floats (this runs for every agent at every pose and step).
        self._t: list[float] = []
        self._seg: list[tuple[float, float, float, float, float, float]] = []
        # (t, _displacement(t)) of the last instant asked for
        self._last: tuple[float, tuple[float, float, float, float]] | None = None
        self._poses: list[tuple[float, float, float]] = []  # (capture, offset x, offset y)
        # (mean offset, spread, newest capture) of _poses
        self._stats: tuple[float, float, float, float] | None = None
        self._suspect: list[tuple[float, float, float]] = []
        self.jumps = 0  # poses believed after a jump
        self.suspect_since: float | None = None
        self.residual = 0.0  # distance of the newest pose from the model's prediction [m]

    # ------------------------------------------------------------------------ model
    def _displacement(self, t: float) -> tuple[float, float, float, float]:
        # A step asks for one instant up to three times (the pose, the estimate, the
        # command); the command log changes only in command() and sent(), which clear this.
        if self._last is not None and self._last[0] == t:
            return self._last[1]
        self._last = (t, out := self._integrate(t))
        return out

    def _integrate(self, t: float) -> tuple[float, float, float, float]:
        k = bisect.bisect_right(self._t, t) - 1
        if k < 0:
            return 0.0, 0.0, 0.0, 0.0
        px, py, vx, vy, ux, uy = self._seg[k]
        held = t - self._t[k]
        if held <= self.command_timeout:
            return lag_xy(px, py, vx, vy, ux, uy, held, self.response_time)
        # The command went stale: the vehicle's failsafe commands zero from then on.
        px, py, vx, vy = lag_xy(px, py, vx, vy, ux, uy, self.command_timeout,
                                self.response_time)
        return lag_xy(px, py, vx, vy, 0.0, 0.0, held - self.command_timeout,
                      self.response_time)

    def displacement(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(Phi(t), v(t))``: displacement since the first command and velocity [m, m/s]."""
        px, py, vx, vy = self._displacement(t)
        return np.array([px, py]), np.array([vx, vy])

    def command(self, t: float, u) -> None:
        """The agent sent command ``u`` ``(2,)`` [m/s] at ``t``; it holds until the next."""
        px, py, vx, vy = self._displacement(t)
        if self._t and t <= self._t[-1]:
            self._t.pop()
            self._seg.pop()
        self._t.append(t)
        self._seg.append((px, py, vx, vy, float(u[0]), float(u[1])))
        self._last = None
        keep_from = t - COMMAND_MEMORY
        while len(self._t) > 2 and self._t[1] <= keep_from:
            self._t.pop(0)
            self._seg.pop(0)

    def sent(self, t: float) -> None:
        """The newest command left at ``t`` [s], later than the instant it was computed
        for (a loaded host computes, then publishes): the vehicle followed the previous
        command until then."""
        if not self._t or t <= self._t[-1]:
            return
        self._t.pop()
        self._last = None
        self.command(t, self._seg.pop()[4:])

    # ------------------------------------------------------------------------ poses
    def pose(self, capture: float, position) -> str:
        """A pose captured at ``capture``. Returns ``"ok"``, ``"suspect"`` or ``"jump"``
        (a suspect position believed after ``jump_confirm``)."""
        px, py = self._displacement(capture)[:2]
        offset = (float(position[0]) - px, float(position[1]) - py)
        if self._poses and capture - self._poses[-1][0] > self.pose_timeout:
            self._poses.clear()  # back after a gap: nothing recent to doubt it against
        if self._poses:
            # Against the newest believed pose carried by the model: a vehicle that does not
            # follow its commands drifts from the model slowly, a swapped body jumps.
            _, rx, ry = self._poses[-1]
            self.residual = math.hypot(offset[0] - rx, offset[1] - ry)
            if self.residual > self.jump_threshold:
                return self._on_suspect(capture, offset)
        self._suspect.clear()
        self.suspect_since = None
        self._poses.append((capture, *offset))
        self._trim(capture)
        return "ok"

    def _on_suspect(self, capture: float, offset: tuple[float, float]) -> str:
        if self._suspect and math.hypot(offset[0] - self._suspect[-1][1],
                                        offset[1] - self._suspect[-1][2]) > \
                self.jump_threshold:
            self._suspect.clear()  # not even consistent with itself: start over
        if not self._suspect:
            self.suspect_since = capture
        self._suspect.append((capture, *offset))
        if capture - self._suspect[0][0] >= self.jump_confirm:
            self._poses = list(self._suspect)
            self._stats = None
            self._suspect.clear()
            self.suspect_since = None
            self.jumps += 1
            self._trim(capture)
            return "jump"
        return "suspect"

    def _trim(self, newest: float) -> None:
        while len(self._poses) > 1 and self._poses[0][0] < newest - OWN_WINDOW:
            self._poses.pop(0)
        self._stats = None

    def _offset_stats(self) -> tuple[float, float, float, float]:
        """Mean offset x, y, its scatter (root of the summed variances) [m], newest
        capture [s]."""
        if self._stats is None:
            # Plain loops (every agent, every pose and step): the sums in order, as sum().
            poses = self._poses
            n = len(poses)
            sx = sy = 0.0
            newest = -math.inf
            for capture, ox, oy in poses:
                sx += ox
                sy += oy
                if capture > newest:
                    newest = capture
            mx, my = sx / n, sy / n
            var = 0.0
            for _, ox, oy in poses:
                var += (ox - mx) ** 2 + (oy - my) ** 2
            self._stats = (mx, my, math.sqrt(var / n) if n > 1 else 0.0, newest)
        return self._stats

    @property
    def has_pose(self) -> bool:
        return bool(self._poses)

    @property
    def last_capture(self) -> float:
        """Capture time of the newest believed pose [s] (-inf before the first)."""
        return self._offset_stats()[3] if self._poses else -math.inf

    def estimate(self, t: float) -> OwnEstimate:
        """The own state at ``t``; needs :attr:`has_pose`."""
        mx, my, spread, newest = self._offset_stats()
        px, py, vx, vy = self._displacement(t)
        x, y = mx + px, my + py
        tau = self.response_time
        return OwnEstimate(position=np.array([x, y]), velocity=np.array([vx, vy]),
                           lead=np.array([x + tau * vx, y + tau * vy]),
                           uncertainty=UNCERTAINTY_SIGMAS * spread, age=t - newest)
