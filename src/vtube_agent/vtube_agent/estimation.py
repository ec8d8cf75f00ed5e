"""What an agent believes about its own vehicle and its neighbours, from late, noisy and
sometimes missing poses (pure maths, no ROS).

Room: layer 1. Three pieces:

* :func:`lag_xy` (and :func:`lag_step` on arrays): the vehicle model agents assume, the
  one :class:`OwnModel` integrates, a first-order velocity lag
  ``dv/dt = (u - v) / T`` integrated exactly over a held command (``T = 0``: ``v = u``).
  The simulated world's vehicles are separate code (``vtube_sim.vehicle``), checked
  against it (``test/test_loop_model.py``).
* :class:`OwnModel`: the agent knows every command it sent, so it knows its own velocity
  through the lag model and its displacement since any pose was captured. Its position now
  is the recent poses' mean offset from the model's displacement, carried to now; a pose
  far from that prediction is suspect (a swapped body, a glitch) and is not believed until
  it has stayed put for ``jump_confirm`` seconds. (The model only carries poses over the
  latency and smooths their noise: a vehicle that does not follow its commands is tracked
  by its poses within ``OWN_WINDOW``.)
* :class:`NeighbourTracker`: neighbours are anonymous positions (no IDs). Each frame is
  associated with tracks by nearest neighbour within a gate; each track's velocity is the
  least-squares slope of its last ``window`` seconds; its position is carried to now.

The **lead point** ``z = p + T v`` is what the controller steers. For the lag model
``dz/dt = v + T (u - v) / T = u``: the lead point is exactly a single integrator driven by
the command, the system the paper's guarantees are for. And the real position follows it
safely: along any direction ``e``, ``e.p`` has an extremum only where ``e.v = 0``, and there
``e.p = e.z``; so a leg that the lead point never comes within ``r_s`` of, the vehicle never
does either (the README gives the argument for pairs).

All times are the agent's own monotonic clock [s]; positions ``(.., 2)`` [m], tube frame.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from vtube_agent.arrays import per_row

#: Own poses whose offsets are averaged [s].
OWN_WINDOW = 0.1
#: How long the command log reaches back [s] (must cover the oldest pose still used).
COMMAND_MEMORY = 5.0
#: Samples kept per neighbour track.
TRACK_CAPACITY = 32
#: Neighbour samples fitted for velocity [s].
TRACK_WINDOW = 0.1
#: A fitted velocity needs this many samples spanning at least this long [s].
TRACK_MIN_SAMPLES, TRACK_MIN_SPAN = 3, 0.015
#: Estimation uncertainties are this many standard deviations.
UNCERTAINTY_SIGMAS = 3.0


def off_line(s, response_time: float):
    """How far a vehicle can depart from the line it flew, per m/s of change in its
    velocity, ``s`` [s] after the change began (``s`` a float or an array): the first-order
    lag's ``s - T (1 - exp(-s / T))`` [m per m/s]; ``T`` = ``response_time`` [s], 0: ``s``
    (the velocity changes at once). Quadratic for ``s`` well below ``T``, then linear."""
    if response_time <= 0.0:
        return s
    return s + response_time * np.expm1(-np.asarray(s) / response_time)


def lag_xy(px, py, vx, vy, ux, uy, dt: float, response_time: float):
    """Exact first-order lag over ``dt`` [s] with the command ``(ux, uy)`` held, component
    by component: the new ``(px, py, vx, vy)`` [m, m/s]. Plain arithmetic, so it takes
    floats (the own model, at every pose and step) or arrays alike. ``response_time`` ``T``
    [s]; 0: ``v = u``."""
    if response_time <= 0.0:
        return px + dt * ux, py + dt * uy, ux, uy
    decay = math.exp(-dt / response_time)
    k = response_time * (1.0 - decay)
    lx, ly = vx - ux, vy - uy
    return px + dt * ux + k * lx, py + dt * uy + k * ly, ux + decay * lx, uy + decay * ly


def lag_step(position, velocity, command, dt: float, response_time: float):
    """:func:`lag_xy` on ``(.., 2)`` arrays: returns the new ``(position, velocity)``
    [m, m/s]."""
    p, v, u = (np.asarray(a, dtype=float) for a in (position, velocity, command))
    px, py, vx, vy = lag_xy(p[..., 0], p[..., 1], v[..., 0], v[..., 1], u[..., 0],
                            u[..., 1], dt, response_time)
    return np.stack([px, py], axis=-1), np.stack([vx, vy], axis=-1)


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
        self._last = None  # (t, _displacement(t)) of the last instant asked for
        self._poses: list[tuple[float, float, float]] = []  # (capture, offset x, offset y)
        self._stats = None  # (mean offset, spread, newest capture) of _poses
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


@dataclass
class NeighbourEstimates:
    """Fresh neighbours now, one row each.

    Attributes:
        position: ``(K, 2)`` [m].
        velocity: ``(K, 2)`` [m/s] (zero until a track has enough samples).
        lead: ``position + T velocity`` ``(K, 2)`` [m].
        uncertainty: ``(K,)`` [m].
        rows: ``(K,)`` each one's track (an index into the tracker's ``keys``).
    """

    position: np.ndarray
    velocity: np.ndarray
    lead: np.ndarray
    uncertainty: np.ndarray
    rows: np.ndarray

    def __len__(self) -> int:
        return self.position.shape[0]


@dataclass
class TrackViews:
    """Every track (fresh or not) carried to each of ``R`` instants.

    Attributes:
        position: ``(R, n, 2)`` [m].
        velocity: ``(n, 2)`` [m/s] (zero until a track has enough samples).
        lead: ``position + T velocity`` ``(R, n, 2)`` [m].
        uncertainty: ``(R, n)`` [m].
        fresh: ``(R, n)``: a sample within the timeout of that instant.
    """

    position: np.ndarray
    velocity: np.ndarray
    lead: np.ndarray
    uncertainty: np.ndarray
    fresh: np.ndarray


class NeighbourTracker:
    """Tracks of anonymous (or keyed) neighbour positions.

    Args:
        gate: Largest distance between a track's prediction and the sample it takes [m];
            below half the smallest separation of two agents (``r_s``) so that association
            is unambiguous.
        timeout: A track with no sample for this long is dropped [s].
        response_time: ``T`` for the lead points [s].
        latency_bound: The declared latency [s]. Once a track's newest sample is older
            than that by ``s``, the neighbour may have done anything since: its uncertainty
            grows by :func:`off_line` ``(s, response_time)`` ``(stale_speed + |v|)`` (``|v|``
            its fitted speed), as far as a vehicle with that lag could have flown off its
            line. Poses that arrive, or are taken, late (a starved process, a starved motion
            capture or network, missed frames) then widen every gap the guard keeps instead
            of hiding a neighbour's moves. Default: never late.
        stale_speed: The fastest a neighbour may fly [m/s] (an agent's
            ``neighbour_speed``, by default its own ``v_m``), where :meth:`views` is not
            given one: the agents of a host share one tracker whatever theirs, and each
            passes its own.
    """

    def __init__(self, gate: float, timeout: float, response_time: float,
                 latency_bound: float = math.inf, stale_speed: float = 0.0):
        self.gate, self.timeout = float(gate), float(timeout)
        self.response_time = float(response_time)
        self.latency_bound, self.stale_speed = float(latency_bound), float(stale_speed)
        self.times = np.full((0, TRACK_CAPACITY), -np.inf)
        self.pos = np.zeros((0, TRACK_CAPACITY, 2))
        self.count = np.zeros(0, np.int64)
        self.keys: list = []
        self.anonymous = np.zeros(0, np.bool_)  # per track: no key (from a frame)
        self._fit = None
        self.jumps = 0  # keyed tracks restarted after a jump

    def __len__(self) -> int:
        return len(self.keys)

    # ----------------------------------------------------------------------- fitting
    def fit(self):
        """Per track: ``(t_mean, p_mean (n, 2), velocity (n, 2), sigma (n,), sxx (n,),
        samples (n,), last (n,))``: the least-squares line of its recent samples."""
        if self._fit is None:
            self._fit = _fit_tracks(self.times, self.pos, TRACK_WINDOW, TRACK_MIN_SAMPLES,
                                    TRACK_MIN_SPAN)
        return self._fit

    def predict(self, t: float) -> np.ndarray:
        """Every track's position at ``t`` ``(n, 2)`` [m]."""
        t_mean, p_mean, velocity = self.fit()[:3]
        return p_mean + velocity * (t - t_mean)[:, None]

    # ---------------------------------------------------------------------- updates
    def _append(self, rows: np.ndarray, capture: float, positions: np.ndarray) -> None:
        slot = self.count[rows] % TRACK_CAPACITY
        self.times[rows, slot] = capture
        self.pos[rows, slot] = positions
        self.count[rows] += 1

    def _add(self, keys: list, capture: float, positions: np.ndarray) -> None:
        k = len(keys)
        times = np.full((k, TRACK_CAPACITY), -np.inf)
        times[:, 0] = capture
        pos = np.zeros((k, TRACK_CAPACITY, 2))
        pos[:, 0] = positions
        self.times = np.concatenate([self.times, times])
        self.pos = np.concatenate([self.pos, pos])
        self.count = np.concatenate([self.count, np.ones(k, np.int64)])
        self.keys.extend(keys)
        self.anonymous = np.array([k is None for k in self.keys], np.bool_)

    def _drop_stale(self, now: float) -> None:
        keep = self.times.max(axis=1) >= now - self.timeout
        if not keep.all():
            self.times, self.pos, self.count = self.times[keep], self.pos[keep], self.count[keep]
            self.keys = [k for k, ok in zip(self.keys, keep, strict=True) if ok]
            self.anonymous = self.anonymous[keep]

    def observe_frame(self, capture: float, positions) -> None:
        """A frame of anonymous positions ``(K, 2)`` captured at ``capture``, every finite
        one tracked (the agent's own too: it leaves itself out when it picks its
        neighbours). One compiled pass filters, associates and appends; new tracks are
        added for what no track took."""
        det = np.ascontiguousarray(positions, dtype=float).reshape(-1, 2)
        fresh = _observe_frame(self.times, self.pos, self.count, self.anonymous, det,
                               capture, self.gate, TRACK_WINDOW, TRACK_MIN_SAMPLES,
                               TRACK_MIN_SPAN)
        if len(fresh):
            self._add([None] * len(fresh), capture, fresh)
        self._fit = None
        self._drop_stale(capture)

    def observe_keyed(self, key, capture: float, position) -> bool:
        """One neighbour's position from its own topic ``key``. Returns False if it jumped
        (farther than the gate from its track's prediction): its track starts over."""
        position = np.asarray(position, dtype=float)
        ok = True
        if key in self.keys:
            row = self.keys.index(key)
            if np.hypot(*(position - self.predict(capture)[row])) > self.gate:
                ok = False
                self.jumps += 1
                self.times[row] = -np.inf
                self.count[row] = 0
            self._append(np.array([row]), capture, position[None])
        else:
            self._add([key], capture, position[None])
        self._fit = None
        self._drop_stale(capture)
        return ok

    def views(self, times, stale_speed=None) -> TrackViews:
        """Every track carried to each of ``times`` ``(R,)`` [s]: one row per instant (the
        agents of a host stepped at their own instants see the tracks as each would alone).
        ``stale_speed``: the fastest a late neighbour may fly, per row ``(R,)`` or one for
        all [m/s] (agents of one host may be told different ones); default the tracker's
        :attr:`stale_speed`."""
        t_mean, p_mean, velocity, sigma, sxx, n, last = self.fit()
        times = np.ascontiguousarray(times, dtype=float)
        position, lead, uncertainty, fresh, any_late = _carry(
            times, t_mean, p_mean, velocity, sigma, sxx, n, last, self.response_time,
            self.latency_bound, self.timeout, UNCERTAINTY_SIGMAS)
        if any_late:  # (else exactly the line's uncertainty)
            late = times[:, None] - last[None] - self.latency_bound
            stale = per_row(self.stale_speed if stale_speed is None else stale_speed,
                            len(times))
            speed = stale[:, None] + np.hypot(velocity[:, 0], velocity[:, 1])[None]
            uncertainty = uncertainty + speed * off_line(np.maximum(late, 0.0),
                                                         self.response_time)
        return TrackViews(position=position, velocity=velocity, lead=lead,
                          uncertainty=uncertainty, fresh=fresh)

    def estimates(self, now: float, stale_speed: float | None = None) -> NeighbourEstimates:
        """Fresh tracks carried to ``now`` (``stale_speed`` as in :meth:`views`)."""
        v = self.views([now], stale_speed)
        fresh = v.fresh[0]
        return NeighbourEstimates(position=v.position[0, fresh], velocity=v.velocity[fresh],
                                  lead=v.lead[0, fresh], uncertainty=v.uncertainty[0, fresh],
                                  rows=np.flatnonzero(fresh))


@njit(cache=True)
def _carry(times, t_mean, p_mean, velocity, sigma, sxx, n, last, response_time,
           latency_bound, timeout, sigmas):
    """Every track carried to each instant (see :meth:`NeighbourTracker.views`): position
    and lead ``(R, n, 2)``, the line's uncertainty and freshness ``(R, n)``, and whether any
    track is later than ``latency_bound`` at any instant. Element by element the
    arithmetic of the array expressions it replaces, in their order (one compiled pass
    instead of a dozen array operations, at every step of every host)."""
    rows, tracks = times.shape[0], t_mean.shape[0]
    position = np.empty((rows, tracks, 2))
    lead = np.empty((rows, tracks, 2))
    uncertainty = np.empty((rows, tracks))
    fresh = np.empty((rows, tracks), np.bool_)
    late = False
    for r in range(rows):
        t = times[r]
        for c in range(tracks):
            ahead = t - t_mean[c]
            x = p_mean[c, 0] + velocity[c, 0] * ahead
            y = p_mean[c, 1] + velocity[c, 1] * ahead
            position[r, c, 0], position[r, c, 1] = x, y
            lead[r, c, 0] = x + response_time * velocity[c, 0]
            lead[r, c, 1] = y + response_time * velocity[c, 1]
            # Standard error of the line at the instant and of the lead point's extra T v.
            h = ahead + response_time
            uncertainty[r, c] = sigmas * (sigma[c] * np.sqrt(1.0 / max(n[c], 1)
                                                             + h * h / sxx[c]))
            fresh[r, c] = last[c] >= t - timeout
            if t - last[c] - latency_bound > 0.0:
                late = True
    return position, lead, uncertainty, fresh, late


@njit(cache=True)
def _fit_tracks(times, pos, window, min_samples, min_span):
    """The least-squares line of each track's samples within ``window`` of its newest."""
    n_tracks, cap = times.shape
    t_mean = np.zeros(n_tracks)
    p_mean = np.zeros((n_tracks, 2))
    velocity = np.zeros((n_tracks, 2))
    sigma = np.zeros(n_tracks)
    sxx = np.full(n_tracks, np.inf)
    count = np.zeros(n_tracks, np.int64)
    last = np.full(n_tracks, -np.inf)
    for r in range(n_tracks):
        newest, k = -np.inf, 0
        for c in range(cap):
            if times[r, c] > newest:
                newest, k = times[r, c], c
        last[r] = newest
        lo = newest - window - 1e-9
        n, st, sx, sy, first = 0, 0.0, 0.0, 0.0, np.inf
        for c in range(cap):
            if times[r, c] >= lo:
                n += 1
                st += times[r, c]
                sx += pos[r, c, 0]
                sy += pos[r, c, 1]
                first = min(first, times[r, c])
        count[r] = n
        if n == 0:
            continue
        tm, xm, ym = st / n, sx / n, sy / n
        s_tt, s_tx, s_ty = 0.0, 0.0, 0.0
        for c in range(cap):
            if times[r, c] >= lo:
                dt = times[r, c] - tm
                s_tt += dt * dt
                s_tx += dt * (pos[r, c, 0] - xm)
                s_ty += dt * (pos[r, c, 1] - ym)
        if n >= min_samples and newest - first >= min_span and s_tt > 0.0:
            vx, vy = s_tx / s_tt, s_ty / s_tt
            res = 0.0
            for c in range(cap):
                if times[r, c] >= lo:
                    dt = times[r, c] - tm
                    ex = pos[r, c, 0] - xm - vx * dt
                    ey = pos[r, c, 1] - ym - vy * dt
                    res += ex * ex + ey * ey
            t_mean[r], p_mean[r, 0], p_mean[r, 1] = tm, xm, ym
            velocity[r, 0], velocity[r, 1] = vx, vy
            sigma[r] = np.sqrt(res / (2.0 * max(n - 2, 1)))
            sxx[r] = s_tt
        else:
            # Not enough for a line: the newest sample, standing still.
            t_mean[r], p_mean[r, 0], p_mean[r, 1] = newest, pos[r, k, 0], pos[r, k, 1]
    return t_mean, p_mean, velocity, sigma, sxx, count, last


@njit(cache=True)
def _assign(det, pred, gate):
    """Greedy one-to-one assignment of detections ``(K, 2)`` to track predictions
    ``(n, 2)`` by increasing distance under the gate: ``(track indices, detection
    indices)``. Agents are at least ``2 r_s`` apart and the gate is below ``r_s``, so the
    nearest match is the right one."""
    k, n = det.shape[0], pred.shape[0]
    # Only distances under the gate can match: sort those (a frame of every agent against
    # every track is K n distances, of which about K are under the gate).
    d = np.empty(k * n)
    flat_of = np.empty(k * n, np.int64)
    c = 0
    for i in range(k):
        for r in range(n):
            dist = np.hypot(det[i, 0] - pred[r, 0], det[i, 1] - pred[r, 1])
            if dist <= gate:
                d[c], flat_of[c] = dist, i * n + r
                c += 1
    order = np.argsort(d[:c], kind="mergesort")
    free_det = np.ones(k, np.bool_)
    free_track = np.ones(n, np.bool_)
    tracks = np.empty(min(k, n), np.int64)
    dets = np.empty(min(k, n), np.int64)
    m = 0
    for o in order:
        flat = flat_of[o]
        i, r = flat // n, flat % n
        if free_det[i] and free_track[r]:
            free_det[i] = False
            free_track[r] = False
            tracks[m], dets[m] = r, i
            m += 1
    return tracks[:m], dets[:m]


@njit(cache=True)
def _observe_frame(times, pos, count, anonymous, det, capture, gate, window, min_samples,
                   min_span):
    """Keep a frame's finite detections, associate them with the anonymous tracks'
    predictions at ``capture`` and append the matches in place. Returns the detections no
    track took."""
    k = det.shape[0]
    keep = np.zeros(k, np.bool_)
    for i in range(k):
        keep[i] = np.isfinite(det[i, 0]) and np.isfinite(det[i, 1])
    chosen = det[keep]
    rows = np.flatnonzero(anonymous)
    taken = np.zeros(chosen.shape[0], np.bool_)
    if rows.shape[0] and chosen.shape[0]:
        t_mean, p_mean, velocity = _fit_tracks(times[rows], pos[rows], window, min_samples,
                                               min_span)[:3]
        pred = np.empty((rows.shape[0], 2))
        for r in range(rows.shape[0]):
            pred[r, 0] = p_mean[r, 0] + velocity[r, 0] * (capture - t_mean[r])
            pred[r, 1] = p_mean[r, 1] + velocity[r, 1] * (capture - t_mean[r])
        tracks, dets = _assign(chosen, pred, gate)
        cap = times.shape[1]
        for m in range(tracks.shape[0]):
            row = rows[tracks[m]]
            slot = count[row] % cap
            times[row, slot] = capture
            pos[row, slot, 0] = chosen[dets[m], 0]
            pos[row, slot, 1] = chosen[dets[m], 1]
            count[row] += 1
            taken[dets[m]] = True
    return chosen[~taken]
