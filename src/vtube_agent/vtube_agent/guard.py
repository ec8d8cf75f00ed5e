"""The discrete-time guard: each control period, limit an agent's approach to a neighbour or
a tube leg to what the remaining gap allows (pure maths, no ROS).

Room: layer 1. The paper's barriers keep agents apart in continuous time, where the command
changes the moment a gap closes. A real agent holds each command for a control period
``H``: at 3 m/s and 50 Hz it moves 6 cm before it can react. The guard is a discrete-time
barrier condition (Agrawal and Sreenath 2017) in its reciprocal form (each agent takes half,
as Wang, Ames and Egerstedt's decentralised CBF does): with the gap
``h_ij = |p_i - p_j| - 2 r_s - e_i - e_j`` (``e`` the uncertainty of each position) the
command must satisfy ``e_ij . u_i <= gamma max(h_ij, 0) / (2 H)``, towards a leg
``e_l . u_i <= gamma max(h_il, 0) / H`` with ``h_il = dist(p_i, leg) - r_s - e_i``. If both
agents of a pair obey it, ``h`` shrinks by at most ``gamma h`` over ``H``. vtube uses
``gamma = 1`` (:data:`GAIN`; every test and campaign ran with it): ``H`` is already the
longest a vehicle can hold a command (``AgentCore`` takes the longer of the vehicle's
``command_timeout``, after which it stops by itself, and the measured periods' 99th
percentile), so the whole gap may be spent in ``H`` and no more: the gap reaches zero at
worst, never below, and the margins in ``h`` (the uncertainties, the smaller of the lead
and the current distance) stay. A smaller ``gamma`` (1/2 would keep the gap positive
through a period twice as long as ``H``) costs throughput in every dense cell.
Zero is always feasible, so a command is first projected onto the constraints (cyclically,
which keeps as much of it as it can) and then, if need be, scaled towards zero.

Legs are constrained along the direction from the lead point, which holds a lagging
vehicle off a straight leg. Round the end of a leg (a corner of the tube pointing into it,
where the safe set is not convex) the vehicle cuts inside the lead point's path, so there a
second constraint, along the direction from the vehicle itself, holds it
(:func:`_corner_limit`; without it the crowd's neck, with vtube's law, came 0.5 mm
inside ``r_s``).

Away from contact (``h > 2 H v_m / gamma``) the guard changes nothing, so the ideal loop
(``H`` = the integration step) flies exactly the paper's law.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from vtube_agent.arrays import per_row
from vtube_agent.neighbourhood import neighbour_pairs

#: gamma: the fraction of a gap that one horizon H may close (see the module text).
GAIN = 1.0
#: Rounds of cyclic projection before the final scaling.
PROJECTION_ROUNDS = 20


@njit(cache=True, inline="always")
def _pair_gap(lead, now, uncert, r_s, a, j):
    """The gap of the pair ``(a, j)`` as the guard sees it, ``h_aj``: the smaller of the
    lead and the current distance, less ``2 r_s`` and both uncertainties [m]; also the
    lead offset ``(dx, dy)`` from ``a`` to ``j`` and its length."""
    dx, dy = lead[j, 0] - lead[a, 0], lead[j, 1] - lead[a, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    cur = np.hypot(now[j, 0] - now[a, 0], now[j, 1] - now[a, 1])
    return min(dist, cur) - 2.0 * r_s - uncert[a] - uncert[j], dx, dy, dist


@njit(cache=True, inline="always")
def _corner_limit(nx, ny, gap, lx, ly, horizon, gain):
    """The most a command may have along ``(nx, ny)``, the unit vector from the vehicle's
    position ``p`` to the nearest point ``C`` of a leg (an end of it), so that ``p`` stays
    in the half-plane ``{x : n.(x - p) <= gap}`` over ``horizon`` [m/s]; ``gap`` is
    ``|C - p| - r_s - e`` [m] and ``(lx, ly)`` the lead offset ``z - p = T v`` [m].

    Why it holds: the lead point ``z`` moves with the command, so ``n.z`` grows by at most
    the limit times the horizon and stays at most ``n.p + gap``; ``n.p`` has an extremum
    only where ``n.v = 0``, where it equals ``n.z`` (vtube_agent.vehicle_model), so ``p`` stays
    in the half-plane too. Every point of the leg lies beyond the line through ``C`` normal
    to ``n`` (``C`` is its nearest to ``p``), so the leg stays ``r_s + e`` away."""
    return gain * max(gap - (nx * lx + ny * ly), 0.0) / horizon


@njit(cache=True)
def smallest_gaps(rows, r_s, lead, now, uncert, pair_i, pair_j):
    """Each row's smallest gap to a neighbour as the guard sees it (:func:`_pair_gap`) [m],
    inf for a row without neighbours: what an agent believed, for its flight log."""
    gaps = np.full(rows, np.inf)
    for p in range(pair_i.shape[0]):
        a = pair_i[p]
        gaps[a] = min(gaps[a], _pair_gap(lead, now, uncert, r_s, a, pair_j[p])[0])
    return gaps


@njit(cache=True, inline="always")
def _pair_limit(lead, now, uncert, r_s, a, j, horizon, share, gain):
    """The most row ``a``'s command may have along the unit vector from its lead point to
    ``j``'s, so that it closes at most ``share`` of their gap (:func:`_pair_gap`) over
    ``horizon`` [s]: ``(limit [m/s], ux, uy)``."""
    gap, dx, dy, dist = _pair_gap(lead, now, uncert, r_s, a, j)
    # horizon / share: 2 H exactly where share is 1/2.
    lim = gain * max(gap, 0.0) / (horizon / share)
    dist = max(dist, 1e-9)
    return lim, dx / dist, dy / dist


@njit(cache=True, inline="always")
def _to_leg(legs, leg, px, py):
    """The offset ``(cx, cy)`` [m] from the point ``(px, py)`` to its nearest point of leg
    ``leg`` (``legs[leg]``: its two ends), and whether that nearest point is an end."""
    ax, ay = legs[leg, 0, 0], legs[leg, 0, 1]
    ex, ey = legs[leg, 1, 0] - ax, legs[leg, 1, 1] - ay
    lam = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
    end = lam <= 0.0 or lam >= 1.0
    lam = min(max(lam, 0.0), 1.0)
    return ax + lam * ex - px, ay + lam * ey - py, end


@njit(cache=True, inline="always")
def _leg_limits(legs, leg, lead, now, uncert, r_s, a, horizon, gain):
    """Row ``a``'s constraints from one leg, over ``horizon`` [s]: along the unit vector
    from its lead point to the leg's nearest point, the most its command may have so that
    it spends at most the gap ``min(d_lead, d_now) - r_s - e`` [m]; and, where either
    point's nearest point is an end of the leg (a convex corner of the tube), along the
    unit vector from the vehicle to it, the corner's limit (:func:`_corner_limit`).
    Returns ``(limit, ux, uy, corner, corner_limit, nx, ny)``."""
    cx, cy, lead_end = _to_leg(legs, leg, lead[a, 0], lead[a, 1])
    d_lead = np.sqrt(cx * cx + cy * cy)
    norm = max(d_lead, 1e-9)
    ux, uy = cx / norm, cy / norm
    cx, cy, now_end = _to_leg(legs, leg, now[a, 0], now[a, 1])
    d_now = np.sqrt(cx * cx + cy * cy)
    norm = max(d_now, 1e-9)
    nx, ny = cx / norm, cy / norm
    gap = min(d_lead, d_now) - r_s - uncert[a]
    lim = gain * max(gap, 0.0) / horizon
    corner = lead_end or now_end
    corner_lim = np.inf
    if corner:
        # Round a leg's end the lead point's constraint does not hold the lagging vehicle:
        # it cuts the corner (5 mm at T = 0.1 s, 25 mm at 0.25 s). The half-plane of the
        # end as seen from the vehicle does.
        corner_lim = _corner_limit(nx, ny, d_now - r_s - uncert[a], lead[a, 0] - now[a, 0],
                                   lead[a, 1] - now[a, 1], horizon, gain)
    return lim, ux, uy, corner, corner_lim, nx, ny


@njit(cache=True, inline="always")
def _project(dirs, lims, count, x, y):
    """The command ``(x, y)`` [m/s] made to satisfy ``dirs[k] . u <= lims[k]`` for the
    first ``count`` constraints: cyclic projection onto each (``PROJECTION_ROUNDS`` at
    most, which keeps as much of the command as it can), then scaled towards zero (always
    feasible where every limit is >= 0) until none is exceeded."""
    for _ in range(PROJECTION_ROUNDS):
        worst = 0.0
        for k in range(count):
            excess = dirs[k, 0] * x + dirs[k, 1] * y - lims[k]
            if excess > 1e-12:
                x -= excess * dirs[k, 0]
                y -= excess * dirs[k, 1]
                worst = max(worst, excess)
        if worst < 1e-9:
            break
    scale = 1.0
    for k in range(count):
        along = dirs[k, 0] * x + dirs[k, 1] * y
        if along > lims[k] + 1e-12:
            scale = min(scale, lims[k] / along)
    return scale * x, scale * y


@njit(cache=True)
def _guard(u, lead, now, pair_i, pair_j, share, rows, legs, inside, uncert, r_s, horizon,
           gain):
    """Rows' commands ``u`` guarded over their pairs (sorted by i; ``share`` of each pair's
    gap its row may close, 1/2 in the reciprocal form) and the legs; ``horizon``
    ``(rows,)``. A constraint whose limit is at least the row's speed cannot bind (the
    projections onto sets that hold zero never lengthen the command) and is left out."""
    out = u.copy()
    n_legs = legs.shape[0]
    start = 0
    for a in range(rows):
        # Constraints of row a: pairs (a, j) are contiguous in pair_i (sorted by i).
        end = start
        while end < pair_i.shape[0] and pair_i[end] == a:
            end += 1
        count = (end - start) + (2 * n_legs if inside[a] else 0)
        if count == 0:
            start = end
            continue
        dirs = np.empty((count, 2))
        lims = np.empty(count)
        c = 0
        speed = np.hypot(u[a, 0], u[a, 1])
        for p in range(start, end):
            lim, ux, uy = _pair_limit(lead, now, uncert, r_s, a, pair_j[p], horizon[a],
                                      share[p], gain)
            if lim < speed:
                dirs[c, 0], dirs[c, 1], lims[c] = ux, uy, lim
                c += 1
        if inside[a]:
            for leg in range(n_legs):
                lim, ux, uy, corner, corner_lim, nx, ny = _leg_limits(
                    legs, leg, lead, now, uncert, r_s, a, horizon[a], gain)
                if lim < speed:
                    dirs[c, 0], dirs[c, 1], lims[c] = ux, uy, lim
                    c += 1
                if corner and corner_lim < speed:
                    dirs[c, 0], dirs[c, 1], lims[c] = nx, ny, corner_lim
                    c += 1
        out[a, 0], out[a, 1] = _project(dirs, lims, c, out[a, 0], out[a, 1])
        start = end
    return out


class Split:
    """Shares of a pair's gap by who is behind (vtube's law; the paper's guard splits in
    halves): the agent behind, the one the gap holds back, may close more of it.

    Both agents of a pair compute, each from its own estimates, ``c`` = the other's
    :meth:`~vtube_msgs_py.tube.Tube.progress` minus its own [m] and take
    ``f(c - tau)`` with ``f(x) = 1/2 + (1/2 - ahead_share) clip(x / scale, -1, 1)`` and
    ``tau = L (e_i + e_j)``: ``L`` a Lipschitz constant of the progress, ``e`` the
    uncertainties of the two positions. ``f`` is non-decreasing and ``f(x) + f(-x) = 1``;
    when every estimate is within its uncertainty of the truth, the two views' ``c`` sum to
    at most ``tau_i + tau_j``, so ``f(c_i - tau_i) + f(c_j - tau_j) <= 1``: together the
    pair still closes at most its whole gap over ``H``. This holds only if **both** agents
    split this way: a swarm flies one guard split.

    Args:
        tube: The tube (whose progress both agents compute alike).
        ahead_share: The least share, the one of an agent clearly ahead (``<= 1/2``).
        scale: Progress difference at which the full asymmetry applies [m].
        margin: How far outside the legs positions may be (for ``L``) [m].
    """

    def __init__(self, tube, ahead_share: float, scale: float, margin: float):
        if not 0.0 < ahead_share <= 0.5:
            raise ValueError(f"guard split: ahead_share must be in (0, 0.5], got "
                             f"{ahead_share!r}")
        if not scale > 0.0:
            raise ValueError(f"guard split: scale must be > 0, got {scale!r}")
        self.tube = tube
        self.ahead_share = float(ahead_share)
        self.scale = float(scale)
        self.lipschitz = tube.progress_lipschitz(margin)

    def shares(self, now: np.ndarray, uncertainty: np.ndarray, pair_i: np.ndarray,
               pair_j: np.ndarray) -> np.ndarray:
        """The share of each pair's gap that its first agent may close, ``(P,)``."""
        progress = self.tube.progress(now)
        c = progress[pair_j] - progress[pair_i] \
            - self.lipschitz * (uncertainty[pair_i] + uncertainty[pair_j])
        return 0.5 + (0.5 - self.ahead_share) * np.clip(c / self.scale, -1.0, 1.0)


class Guard:
    """The guard for one tube and safety radius.

    Args:
        legs: Tube leg segments ``(2N, 2, 2)`` [m] (``Tube.leg_segments``).
        safety_radius: ``r_s`` [m].
        gain: gamma (default :data:`GAIN`).
        split: How a pair's gap is shared (default: in halves, the reciprocal form).
    """

    def __init__(self, legs: np.ndarray, safety_radius: float, gain: float = GAIN,
                 split: Split | None = None):
        self.legs = np.ascontiguousarray(legs, dtype=float)
        self.safety_radius = float(safety_radius)
        self.gain = float(gain)
        self.split = split
        #: The least share of a gap a row may close.
        self.least_share = 0.5 if split is None else split.ahead_share

    def apply(self, commands, lead, now=None, horizon=1e-3, inside=None,
              uncertainty=None, active=None, candidates=None) -> np.ndarray:
        """Guarded commands of rows ``0..rows-1``.

        Args:
            commands: ``(rows, 2)`` [m/s], e.g. a law's output.
            lead: Where each agent is heading to be controlled ``(M, 2)`` [m]: its position,
                or its lead point when the vehicle lags (see ``vtube_agent.vehicle_model``).
            now: Current position estimates ``(M, 2)`` [m] (default: ``lead``).
            horizon: ``H``, the time until this agent's next command [s]: one for every
                row, or ``(rows,)``.
            inside: ``(rows,)`` whether each commanded agent is inside the tube (legs are
                guarded only then; default all).
            uncertainty: ``(M,)`` uncertainty of each position [m] (default 0).
            active: ``(M,)`` agents that count (default all; arrived ones do not).
            candidates: ``(pair_i, pair_j)`` sorted by i then j: each row's own
                neighbours (a host guarding several agents, each with its own view);
                default every agent near enough to matter.
        """
        u = np.ascontiguousarray(commands, dtype=float).reshape(-1, 2)
        rows = u.shape[0]
        lead = np.ascontiguousarray(lead, dtype=float).reshape(-1, 2)
        now = lead if now is None else np.ascontiguousarray(now, dtype=float).reshape(-1, 2)
        m = lead.shape[0]
        uncert = np.zeros(m) if uncertainty is None else np.ascontiguousarray(
            uncertainty, dtype=float)
        active = np.ones(m, bool) if active is None else np.asarray(active, dtype=bool)
        inside = np.ones(rows, bool) if inside is None else np.asarray(inside, dtype=bool)
        horizons = per_row(horizon, rows)
        if not (horizons > 0).all():
            raise ValueError(f"guard horizon: must be > 0, got {horizon!r}")
        if candidates is None:
            speed = float(np.sqrt((u * u).sum(axis=1)).max()) if rows else 0.0
            reach = (2.0 * self.safety_radius + 2.0 * float(uncert.max(initial=0.0))
                     + float(horizons.max(initial=0.0)) * speed
                     / (self.gain * self.least_share) + 1e-9)
            pair_i, pair_j = neighbour_pairs(lead, reach, active, rows)
        else:
            pair_i, pair_j = (np.ascontiguousarray(c, np.int64) for c in candidates)
            keep = active[pair_i] & active[pair_j]
            pair_i, pair_j = pair_i[keep], pair_j[keep]
        share = np.full(len(pair_i), 0.5) if self.split is None else \
            self.split.shares(now, uncert, pair_i, pair_j)
        return _guard(u, lead, now, pair_i, pair_j, share, rows, self.legs,
                      inside & active[:rows], uncert, self.safety_radius, horizons, self.gain)
