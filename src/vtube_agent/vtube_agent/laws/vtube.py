"""``vtube``: the paper's modified law with passing, a law of vtube's own (pure maths, no
ROS).

Room: layer 1, pure maths, beside ``vtube_agent.laws.paper`` (which stays the paper's,
bit for bit). Everything of ``modified`` is kept: the line term, the keeping barrier, the
entry wall, the switching logic, saturation and arrival. The agent avoidance term changes,
and the barriers' pushes are capped for held commands; with ``k_pass = 0`` and
``k_hold = 0`` (or no control period given) the law is ``modified`` bit for bit.

**A push no stiffer than the hold** (``k_hold``). The paper's avoidance is a
continuous-time barrier: just inside the avoidance range (``r_a + r_s``) its push grows
by hundreds of m/s per metre. An agent that holds each command for a control period ``h``
then crosses the range's edge back and forth, and its command chatters from one period to
the next (lab_park at 50 Hz: 0.15 to 0.21 m/s a step, across its line; 1.6 s of its 2.7 s
lost in the harshest loop). vtube caps each pair's push so that, held for ``k_hold h``, it
moves the agent at most back to the edge: ``|b_ij (p_i - p_j)| <= (r_a + r_s - |p_i -
p_j|) / (k_hold h)``. With ``k_hold = 1`` the pair's distance settles within one period
(a deadbeat step) where the paper's overshoots. The keeping barriers are capped
alike: a leg's push at distance ``d`` (and the entry's, in the first
quadrangle) is at most ``(r_a - d) / (k_hold h)``: in lab_park's bend the back row
chattered between a neighbour and the leg, whose push was still the paper's. Near contact
the caps still exceed any speed the line term asks for, and safety under held commands
stays the guard's.

**Passing** (``k_pass``). With the paper's law an agent right behind a slower one is held
by the avoidance term ``b_ij (p_i - p_j)``, which points straight back, and trails it: the
trap is an exact equilibrium that only noise escapes. vtube adds, for every neighbour ``j``
ahead of ``i`` (along ``i``'s ``t_c``), the same term turned a quarter turn towards the
side of ``j`` that ``i`` is already on (to the left when level with it)::

    v_i += k_pass * w_ij * rho_ij * b_ij * R (p_i - p_j)

* ``R`` is the rotation by +-90 deg. ``R (p_i - p_j)`` is perpendicular to ``p_i - p_j``, so
  the term **changes no distance of that pair** (whatever ``j`` does); it moves ``i`` round
  ``j``, never towards it.
* ``w_ij = max(0, t_c . (p_j - p_i) / |p_i - p_j|)``: 1 for a neighbour straight ahead, 0
  for one beside or behind. Only the agent behind turns, so two agents never circle each
  other, and a pair side by side is left as the paper flies it.
* ``rho_ij`` is the room beside ``j`` on that side: 0 where another neighbour is beside
  ``i`` on it (more than ``r_s`` across, within ``r_a + r_s`` along: going round would only
  press against it), else by ``j``'s lateral distance to the leg there: 0 below ``3 r_s``
  (no room for ``i`` at ``2 r_s`` from ``j`` and ``r_s`` from the leg), 1 from
  ``2 r_s + r_a``, the paper's cubic step in between. Where that side has no room and the
  other has, ``i`` goes round the other side. In a single-file tube there is no room on
  either side and nobody turns.
* Near contact ``b_ij`` grows without bound and the term with it, but at most ``k_pass``
  times the paper's avoidance: the two together are the paper's turned by at most
  ``atan(k_pass)`` (14 deg at the default 0.25), whose component away from ``j`` is the
  paper's, so the barrier still dominates near contact.

**The guard's split** (``ahead_share``). Under held commands safety is the guard's
(``vtube_agent.guard``), for vtube as for ``modified``. In crowds the guard binds on most
steps, nearly always on a neighbour ahead (``test/bench/bench_guard.py``: 61 % of the
agent-steps of ``crowd`` under the harshest campaign loop, 88 % of the binding constraints
a neighbour ahead). Its reciprocal form leaves each agent half of a pair's gap; the agent
ahead, flying away, hardly uses its half. vtube's guard gives the agent behind the larger
share, by the pair's progress along the tube (:class:`~vtube_agent.guard.Split`), so that
the two shares still sum to at most one whatever the two agents' estimates (within their
uncertainties): every agent of a swarm must then fly vtube (or another law with the same
split).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from vtube_agent.barrier import MIN_DISTANCE, avoidance_gain, sigma
from vtube_agent.guard import Split
from vtube_agent.laws.paper import BIG, PaperSettings, _PaperLaw
from vtube_msgs_py.settings import setting


@dataclass(frozen=True)
class VtubeSettings(PaperSettings):
    """The paper's gains (``modified``'s) and vtube's passing gain."""

    k_pass: float = setting(0.25, "vtube law: passing gain, the quarter-turned avoidance "
                            "towards a neighbour ahead over the paper's (0: modified)", "",
                            0.0, BIG)
    k_hold: float = setting(1.0, "vtube law: a pair's push apart or a wall's (a leg, the "
                            "entry), held for a control period, moves an agent at most back "
                            "to the edge of its range in this many periods (0: the paper's "
                            "barriers)", "", 0.0, BIG)
    ahead_share: float = setting(0.1, "vtube law: the real loop's guard leaves an agent "
                                 "clearly ahead this share of a pair's gap, the one behind "
                                 "the rest (0.5: the reciprocal halves)", "", 0.0, 0.5,
                                 low_open=True)


@njit(cache=True)
def passing_avoidance(pos, k, pair_i, pair_j, rows, t, u, lat, gains, k_pass, hold):
    """``sum_j b_ij (p_i - p_j)`` (as :func:`~vtube_agent.barrier.avoidance_sums`, summed in
    the same order) plus the passing term of the module text, for rows ``0..rows-1``,
    ``(rows, 2)`` [m/s]. ``k`` is each position's trapezoid; ``gains`` as the paper law's."""
    r_s, r_a, k2, eps_m, eps_s = gains[0], gains[1], gains[3], gains[5], gains[6]
    room_low, room_high = 3.0 * r_s, 2.0 * r_s + r_a
    reach = r_a + r_s
    out = np.zeros((rows, 2))
    # A side of row i is taken when a neighbour is beside i on it (more than r_s across,
    # within reach along): going round there would only press against it.
    taken = np.zeros((rows, 2), np.bool_)
    if k_pass > 0.0:
        for p in range(pair_i.shape[0]):
            i, j = pair_i[p], pair_j[p]
            if i >= rows:
                continue
            c = k[i]
            dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
            along = dx * t[c, 0] + dy * t[c, 1]
            across = dx * u[c, 0] + dy * u[c, 1]
            if abs(along) < reach:
                if across < -r_s:
                    taken[i, 0] = True
                elif across > r_s:
                    taken[i, 1] = True
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        if i >= rows:
            continue
        dx, dy = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
        r = math.sqrt(dx * dx + dy * dy)
        b = avoidance_gain(r, r_s, r_a, k2, eps_m, eps_s)
        if hold > 0.0 and b > 0.0:
            # Held for `hold`, the push away from j moves i at most back to the edge of
            # the avoidance range: no stiffer than the hold can follow (no chatter).
            b = min(b, (reach - r) / (hold * max(r, MIN_DISTANCE)))
        out[i, 0] += b * dx
        out[i, 1] += b * dy
        if b == 0.0 or k_pass == 0.0:
            continue
        c = k[i]
        ahead = -(dx * t[c, 0] + dy * t[c, 1]) / max(r, MIN_DISTANCE)
        if ahead <= 0.0:
            continue
        # Room beside j on each side, along u (pointing right) in i's trapezoid, where no
        # neighbour is beside i.
        s = pos[j, 0] * t[c, 0] + pos[j, 1] * t[c, 1]
        across = pos[j, 0] * u[c, 0] + pos[j, 1] * u[c, 1]
        room_left = 0.0 if taken[i, 0] else \
            1.0 - sigma(across - (lat[c, 0] + lat[c, 1] * s), room_low, room_high)[0]
        room_right = 0.0 if taken[i, 1] else \
            1.0 - sigma(lat[c, 2] + lat[c, 3] * s - across, room_low, room_high)[0]
        # The side i is on (left when level), or the other where that one has no room.
        left = dx * u[c, 0] + dy * u[c, 1] <= 0.0
        if (room_left if left else room_right) == 0.0:
            left = not left
        room = room_left if left else room_right
        if room == 0.0:
            continue
        g = k_pass * ahead * room * b
        # Left of the way from i to j is R_cw(p_i - p_j) = (dy, -dx); right is (-dy, dx).
        if left:
            out[i, 0] += g * dy
            out[i, 1] -= g * dx
        else:
            out[i, 0] -= g * dy
            out[i, 1] += g * dx
    return out


class VtubeLaw(_PaperLaw):
    """``modified`` with passing (see the module text)."""

    name = "vtube"
    Settings = VtubeSettings
    settings: VtubeSettings

    def __init__(self, tube, safety_radius, avoidance_radius, settings=None):
        super().__init__(tube, safety_radius, avoidance_radius, settings or VtubeSettings())

    def guard_split(self) -> Split:
        """The agent behind takes the larger share of a pair's gap (``ahead_share``), in
        full from one safety radius of progress apart."""
        return Split(self.tube, self.settings.ahead_share, self.safety_radius,
                     self.safety_radius)

    def keeping_hold(self, dt=None) -> float:
        """``k_hold`` periods [s] (0 with no period given): the legs' and the entry's
        pushes are capped as a pair's, over the same hold."""
        return self.settings.k_hold * dt if dt else 0.0

    def avoidance(self, pos, k, pair_i, pair_j, rows: int, dt=None) -> np.ndarray:
        geo = self.geometry
        return passing_avoidance(pos, k, pair_i, pair_j, rows, geo.t, geo.u, geo.lat,
                                 self.gains, self.settings.k_pass, self.keeping_hold(dt))
