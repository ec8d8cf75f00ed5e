"""What an agent believes about its neighbours: tracks of anonymous positions (no IDs),
from late, noisy and sometimes missing frames (pure maths, no ROS).

Room: layer 1, what the agents believe. :class:`NeighbourTracker`: each frame is associated
with tracks by nearest neighbour within a gate; each track's velocity is the least-squares
slope of its last ``TRACK_WINDOW`` seconds (:class:`TrackFit`); its position is carried to
each instant asked for, with its uncertainty, grown by how far a late neighbour may have
flown off its line (``vtube_agent.vehicle_model.off_line``). One tracker serves every agent
of a host (``vtube_agent.hosting``).

All times are the agent's own clock [s]; positions ``(.., 2)`` [m], tube frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from vtube_agent.arrays import per_row
from vtube_agent.vehicle_model import UNCERTAINTY_SIGMAS, off_line

#: Samples kept per neighbour track.
TRACK_CAPACITY = 32
#: Neighbour samples fitted for velocity [s].
TRACK_WINDOW = 0.1
#: A fitted velocity needs this many samples spanning at least this long [s].
TRACK_MIN_SAMPLES, TRACK_MIN_SPAN = 3, 0.015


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


class TrackFit(NamedTuple):
    """Per track, the least-squares line of its recent samples (``n`` tracks).

    Attributes:
        t_mean: ``(n,)`` the samples' mean time [s].
        p_mean: ``(n, 2)`` their mean position [m].
        velocity: ``(n, 2)`` the line's slope [m/s] (zero below ``TRACK_MIN_SAMPLES``).
        sigma: ``(n,)`` the residuals' standard deviation [m].
        sxx: ``(n,)`` the sum of squared time offsets from ``t_mean`` [s^2].
        samples: ``(n,)`` how many samples the line fits.
        last: ``(n,)`` the newest sample's time [s].
    """

    t_mean: np.ndarray
    p_mean: np.ndarray
    velocity: np.ndarray
    sigma: np.ndarray
    sxx: np.ndarray
    samples: np.ndarray
    last: np.ndarray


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
        self._fit: TrackFit | None = None
        self.jumps = 0  # keyed tracks restarted after a jump

    def __len__(self) -> int:
        return len(self.keys)

    # ----------------------------------------------------------------------- fitting
    def fit(self) -> TrackFit:
        """Per track, the least-squares line of its recent samples."""
        if self._fit is None:
            self._fit = TrackFit(*_fit_tracks(self.times, self.pos, TRACK_WINDOW,
                                              TRACK_MIN_SAMPLES, TRACK_MIN_SPAN))
        return self._fit

    def predict(self, t: float) -> np.ndarray:
        """Every track's position at ``t`` ``(n, 2)`` [m]."""
        fit = self.fit()
        t_mean, p_mean, velocity = fit.t_mean, fit.p_mean, fit.velocity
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
        fit = self.fit()
        velocity, last = fit.velocity, fit.last
        times = np.ascontiguousarray(times, dtype=float)
        position, lead, uncertainty, fresh, any_late = _carry(
            times, fit.t_mean, fit.p_mean, velocity, fit.sigma, fit.sxx, fit.samples, last,
            self.response_time, self.latency_bound, self.timeout, UNCERTAINTY_SIGMAS)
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
