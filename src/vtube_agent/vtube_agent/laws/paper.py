"""The paper's two control laws with its switching logic (pure maths, no ROS).

Room: layer 1, pure maths. Both laws run one compiled kernel (numba) over the same pairs
in the same order, whether a node commands one agent or the simulator all of them, so the
two agree exactly.

* ``modified``: eq. (controller2) on the trapezoid chosen by eq. (switching):
  ``v = sat(v_m t_c + sum_j b_ij (p_i - p_j) - (I - P_t) c_i, v_m)`` with the closed-form
  keeping term (docs/paper-notes.md, item 3).
* ``panel``: eq. (controller1), the theoretical law, with the line term towards the
  modified finishing line and single-panel keeping terms ``V_tl = -k3 phi`` (sign fixed,
  item 1) on legs extended backwards by ``panel_extension``.

Arrival (Assumption 2, item 7): an agent past the finishing line (within ``eps_0``) flies
on at ``v_m t_c,N`` and every agent ignores it, unless the caller keeps arrived agents as
neighbours (``keep_arrived``: they park in an exit area, ``vtube_agent.parking``, whose
law then commands them). The entry is a wall: in ``Q_1`` the keeping barrier also acts on
the distance past the start section (zero farther than ``r_a``, so a start away from the
entry flies the paper's law bit for bit).
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from vtube_agent.barrier import (
    MIN_DISTANCE,
    avoidance_gain,
    avoidance_sums,
    barrier,
    panel_potential_gradient,
    saturate,
)
from vtube_agent.laws import Commands, Law, as_points, as_speeds
from vtube_agent.neighbourhood import pairs_within
from vtube_msgs_py.settings import Settings, setting
from vtube_msgs_py.tube import Tube, TubeError, locate_points, rot90_cw

BIG = 1e9


@dataclass(frozen=True)
class PaperSettings(Settings):
    """Gains of the paper's laws (a scenario's ``controller`` section, the agent node's
    parameters of the same names)."""

    SECTION = "controller"

    k1: float = setting(1.0, "line approaching gain of the panel law", "1/s", 0.0, BIG,
                        low_open=True)
    k2: float = setting(1.0, "agent avoidance gain", "", 0.0, BIG, low_open=True)
    k3: float = setting(1.0, "tube keeping gain", "", 0.0, BIG, low_open=True)
    eps_m: float = setting(1e-6, "eps_m of V_m", "", 0.0, 1.0, low_open=True)
    eps_s: float = setting(1e-6, "eps_s of s()", "", 0.0, 0.49, low_open=True)
    eps_t: float = setting(1e-6, "eps_t of V_t", "", 0.0, 1.0, low_open=True)
    eps_0: float = setting(0.0, "arrival tolerance of Assumption 2", "m", 0.0, 100.0)
    panel_extension: float = setting(1.0e6, "panel law: leg extension behind each "
                                     "trapezoid", "m", 0.0, BIG, low_open=True)


#: Arrays of the switching logic, passed to the kernel as one tuple. Trapezoid
#: k = 2 (q - 1) + 0 is ``T_Qq,i`` and k = 2 (q - 1) + 1 is ``T_Qq,b``; an empty bottom
#: trapezoid (straight joint, Proposition 2) repeats the inscribed one.
Geometry = namedtuple("Geometry", [
    "t",          # (2N, 2) forward unit normal of trapezoid k
    "u",          # (2N, 2) lateral unit vector pointing right
    "lat",        # (2N, 4): u.p_l(s) = lat[0] + lat[1] s, u.p_r(s) = lat[2] + lat[3] s
    "margin",     # (2N,) revised safety radius used on trapezoid k [m]
    "outer",      # (2N,) outer knot of sigma_t on trapezoid k [m]
    "panels",     # (2N, 2, 2, 2): [side l/r][extended start, finishing vertex] [m]
    "start",      # (2N, 2, 2): start vertices [side l/r] [m]
    "sections",   # (N+1, 3): t_c,q and t_c,q . p_fl,q
    "inscribed",  # (N,) t_c,q . p'_s,q
])


@lru_cache(maxsize=16)
def geometry(tube: Tube, safety_radius: float, avoidance_radius: float,
             panel_extension: float) -> Geometry:
    """The switching logic's arrays for a tube and radii (cached)."""
    inscribed_margin, bottom_margin = tube.switching_margins(safety_radius)
    rows = []
    for q in range(1, tube.n_quads + 1):
        inscribed = tube.inscribed_trapezoid(q)
        bottom = tube.bottom_trapezoid(q)
        rows.append((inscribed, inscribed_margin[q - 1]))
        rows.append((bottom, bottom_margin[q - 1]) if bottom is not None else rows[-1])
    t = np.array([r[0].t_c for r in rows])
    u = rot90_cw(t)

    def lateral(points, legs):
        # The leg line through P with direction d meets t.x = s at P + (s - t.P)/(t.d) d.
        dirs = np.repeat(legs, 2, axis=0)
        beta = (u * dirs).sum(1) / (t * dirs).sum(1)
        return (u * points).sum(1) - beta * (t * points).sum(1), beta

    finish = np.array([[r[0].fl, r[0].fr] for r in rows])
    start = np.array([[r[0].sl, r[0].sr] for r in rows])
    margin = np.array([r[1] for r in rows])
    back = start - finish
    back_len = np.linalg.norm(back, axis=2, keepdims=True)
    ext = finish + back * (1.0 + panel_extension / np.maximum(back_len, MIN_DISTANCE))
    return Geometry(
        t=t, u=u,
        lat=np.column_stack(lateral(finish[:, 0], tube.left_legs)
                            + lateral(finish[:, 1], tube.right_legs)),
        margin=margin,
        # sigma_t = sigma(d_t, r'_s, r_a). A bottom margin can reach r_a at a sharp turn;
        # there the barrier starts where the perpendicular distance to the leg is r_a.
        outer=np.where(margin < avoidance_radius, avoidance_radius,
                       margin * avoidance_radius / safety_radius),
        panels=np.stack([ext, finish], axis=2),
        start=start,
        sections=tube.section_lines,
        inscribed=tube.inscribed_start_offset(),
    )


@njit(cache=True)
def trapezoid_index(pos, q, sections, inscribed):
    """Eq. (switching): trapezoid k of each point given its quadrangle q (1..N+1): the
    bottom trapezoid ``T_Qq,b`` behind ``p'_s,q``, else the inscribed ``T_Qq,i``."""
    n = inscribed.shape[0]
    k = np.empty(pos.shape[0], np.int64)
    for a in range(pos.shape[0]):
        qi = min(q[a], n) - 1
        s = sections[qi + 1, 0] * pos[a, 0] + sections[qi + 1, 1] * pos[a, 1]
        k[a] = 2 * qi + (1 if s < inscribed[qi] else 0)
    return k


@njit(cache=True, inline="always")
def _held(dv, x, outer, hold):
    """A keeping barrier's slope ``dv`` at distance ``x`` (zero from ``outer`` on) capped so
    that its push, held ``hold`` [s], moves the agent at most back to ``outer`` [m]; as it
    is for ``hold`` 0 (the paper's laws)."""
    if hold > 0.0 and dv < 0.0:
        return max(dv, (x - outer) / hold)
    return dv


@njit(cache=True)
def _commands(pos, vm, k, arrived, avoidance, rows, geo, gains, panel_law, hold=0.0):
    """Commands of agents 0..rows-1 from their avoidance terms ``avoidance`` ``(rows, 2)``
    (the paper's: :func:`~vtube_agent.barrier.avoidance_sums`), added to in place.

    ``gains`` is ``(r_s, r_a, k1, k2, k3, eps_m, eps_s, eps_t)``. ``hold`` [s] > 0 caps the
    keeping barriers' pushes (a leg's, the entry's) so that, held that long, each moves the
    agent at most back to the edge of its range (the vtube law's ``k_hold``); 0, as the
    paper's laws call it: the paper's barriers, bit for bit.
    """
    r_s, r_a, k1, k3, eps_s, eps_t = gains[0], gains[1], gains[2], gains[4], gains[6], gains[7]
    t, u, lat, margin, outer, panels = geo.t, geo.u, geo.lat, geo.margin, geo.outer, geo.panels
    t_last = geo.sections[-1, :2]
    out = avoidance
    for a in range(rows):
        px, py, v_max = pos[a, 0], pos[a, 1], vm[a]
        if arrived[a]:
            # Removed from the tube (item 7): fly on along t_c,N.
            out[a, 0], out[a, 1] = v_max * t_last[0], v_max * t_last[1]
            continue
        c = k[a]
        tx, ty = t[c, 0], t[c, 1]
        if not panel_law:
            # Eq. (controller2): v = sat(v_m t_c + sum_j b_ij p~_ij - (I - P_t) c_i, v_m).
            ux, uy = u[c, 0], u[c, 1]
            s = px * tx + py * ty
            lat_l = lat[c, 0] + lat[c, 1] * s
            lat_r = lat[c, 2] + lat[c, 3] * s
            w = px * ux + py * uy - 0.5 * (lat_l + lat_r)
            d_t = 0.5 * (lat_r - lat_l) - abs(w)
            _, dv = barrier(d_t, margin[c], outer[c], k3, eps_t, eps_s)
            dv = _held(dv, d_t, outer[c], hold)
            # -(I - P_t) c_i = dV_t/dd_t sign(w) u (item 3); dV_t/dd_t <= 0.
            side = 1.0 if w > 0.0 else (-1.0 if w < 0.0 else 0.0)
            out[a, 0] += v_max * tx + dv * side * ux
            out[a, 1] += v_max * ty + dv * side * uy
        else:
            # Eq. (controller1): v = -sat(P_t sat(k1 p~'_l) - sum_j b_ij p~_ij + dV_tl + dV_tr)
            # with V_t = -k3 phi (item 1) and the modified finishing line p_fr + v_m/k1 t_c.
            fx, fy = panels[c, 1, 1, 0], panels[c, 1, 1, 1]
            e = k1 * ((px - fx) * tx + (py - fy) * ty) - v_max
            e = min(max(e, -v_max), v_max)
            out[a, 0] -= e * tx
            out[a, 1] -= e * ty
            for side in range(2):
                gx, gy = panel_potential_gradient(
                    px, py, panels[c, side, 0, 0], panels[c, side, 0, 1],
                    panels[c, side, 1, 0], panels[c, side, 1, 1], r_s)
                out[a, 0] += k3 * gx
                out[a, 1] += k3 * gy
        if c < 2:
            # The entry is a wall: in Q_1 keep r_s from the start section as from a leg,
            # with the keeping barrier on the distance past the start line, pushing along
            # t_c,0 (zero, bit for bit, farther than r_a).
            t0x, t0y = geo.sections[0, 0], geo.sections[0, 1]
            past = px * t0x + py * t0y - geo.sections[0, 2]
            _, dv = barrier(past, r_s, r_a, k3, eps_t, eps_s)
            dv = _held(dv, past, r_a, hold)
            out[a, 0] -= dv * t0x
            out[a, 1] -= dv * t0y
        out[a, 0], out[a, 1] = saturate(out[a, 0], out[a, 1], v_max)
    return out


class _PaperLaw(Law):
    """The paper's laws; subclasses choose the tube keeping term."""

    Settings = PaperSettings
    settings: PaperSettings
    panel = False
    neighbour_lists = True
    takes_bias = True

    def __init__(self, tube, safety_radius, avoidance_radius, settings=None):
        super().__init__(tube, safety_radius, avoidance_radius, settings or PaperSettings())
        s = self.settings
        self.geometry = geometry(tube, self.safety_radius, self.avoidance_radius,
                                 s.panel_extension)
        self.gains = np.array([self.safety_radius, self.avoidance_radius, s.k1, s.k2, s.k3,
                               s.eps_m, s.eps_s, s.eps_t])
        self.reach = self.avoidance_radius + self.safety_radius

    @property
    def arrival_tolerance(self) -> float:
        """``eps_0`` [m]."""
        return self.settings.eps_0

    def locate(self, positions) -> tuple[np.ndarray, np.ndarray]:
        """``(quadrangle (M,), trapezoid index (M,))`` of each position."""
        return self._locate(as_points("positions", positions))

    def _locate(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, _ = locate_points(pos, self.tube.halfplane_table, self.tube.finish_line,
                             self.settings.eps_0)
        return q, trapezoid_index(pos, q, self.geometry.sections, self.geometry.inscribed)

    def select(self, positions):
        """Eq. (switching) for each position ``(M, 2)``.

        Returns:
            ``(quadrangle, bottom, arrived)``: quadrangle q (1..N) whose trapezoids apply,
            whether the bottom trapezoid ``T_Qq,b`` (else ``T_Qq,i``) is used, and arrival.
        """
        q, k = self.locate(positions)
        present = self.tube.bottom_trapezoids_present[k // 2]
        return k // 2 + 1, (k % 2 == 1) & present, q > self.tube.n_quads

    def commands(self, positions, max_speeds, rows=None, arrived=None, velocities=None,
                 dt=None, keep_arrived=False, candidates=None, bias=None) -> Commands:
        pos = as_points("positions", positions)
        rows = pos.shape[0] if rows is None else rows
        vm = as_speeds(max_speeds, rows)
        q, k = self._locate(pos)
        done = q > self.tube.n_quads
        if arrived is not None:
            done = done | np.asarray(arrived, dtype=bool)
        active = np.ones(len(pos), bool) if keep_arrived else ~done
        pair_i, pair_j = pairs_within(pos, self.reach, active, rows, candidates)
        avoidance = self.avoidance(pos, k, pair_i, pair_j, rows, dt)
        if bias is not None:
            # A held-up agent's detour (vtube_agent.detour), inside the saturation.
            avoidance += bias
        out = _commands(pos, vm, k, done, avoidance, rows, self.geometry, self.gains,
                        self.panel, self.keeping_hold(dt))
        return Commands(out, np.where(done, self.tube.n_quads + 1, q)[:rows], done[:rows])

    def pair_gain(self, distance: float) -> float:
        """The avoidance gain ``b_ij`` at a pair's distance [m] (:func:`avoidance_gain`)
        [1/s]."""
        g = self.gains
        return avoidance_gain(distance, g[0], g[1], g[3], g[5], g[6])

    def keeping_hold(self, dt=None) -> float:
        """How long a keeping barrier's push is taken to be held, for its cap [s] (see
        :func:`_commands`); the paper's laws: 0, no cap."""
        return 0.0

    def avoidance(self, pos, k, pair_i, pair_j, rows: int, dt=None) -> np.ndarray:
        """``sum_j b_ij (p_i - p_j)`` of rows ``0..rows-1`` over the pairs, ``(rows, 2)``
        [m/s]; ``k`` is each position's trapezoid and ``dt`` how long the command is held
        (for laws that use them; the paper's does not)."""
        g = self.gains
        return avoidance_sums(pos, pair_i, pair_j, rows, g[0], g[1], g[3], g[5], g[6])


class ModifiedLaw(_PaperLaw):
    """Eq. (controller2) with eq. (switching)."""

    name = "modified"


class PanelLaw(_PaperLaw):
    """Eq. (controller1), single-panel keeping terms, with eq. (switching)."""

    name = "panel"
    panel = True

    def check_tube(self) -> None:
        super().check_tube()
        check_panel_directions(self.tube, self.safety_radius, self.avoidance_radius,
                               self.settings)


def check_panel_directions(tube: Tube, safety_radius: float, avoidance_radius: float,
                           settings: PaperSettings, samples: int = 15) -> float:
    """DirL2/DirR2: in every trapezoid of the switching logic, at sample points farther than
    ``r'_s`` from both legs (where agents are kept), each panel's velocity contribution
    ``k3 grad(phi)`` has a non-negative component along ``t_c`` and points away from its leg.

    Returns:
        The smallest forward component found [m/s].

    Raises:
        vtube_msgs_py.tube.TubeError: a sample point violates the conditions.
    """
    geo = geometry(tube, safety_radius, avoidance_radius, settings.panel_extension)
    grid = np.linspace(0.0, 1.0, samples)
    a, b = (g.reshape(-1, 1) for g in np.meshgrid(grid, grid))
    worst = np.inf
    for c in range(geo.t.shape[0]):
        ext, finish, start = geo.panels[c, :, 0], geo.panels[c, :, 1], geo.start[c]
        left = start[0] + a * (finish[0] - start[0])
        right = start[1] + a * (finish[1] - start[1])
        pts = left + b * (right - left)
        tx, ty = geo.t[c]
        s = pts @ geo.t[c]
        lat_l = geo.lat[c, 0] + geo.lat[c, 1] * s
        lat_r = geo.lat[c, 2] + geo.lat[c, 3] * s
        w = pts @ geo.u[c] - 0.5 * (lat_l + lat_r)
        pts = pts[0.5 * (lat_r - lat_l) - np.abs(w) > geo.margin[c]]
        legs = finish - start
        legs /= np.linalg.norm(legs, axis=1, keepdims=True)
        for side, inward in ((0, rot90_cw(legs[0])), (1, -rot90_cw(legs[1]))):
            for px, py in pts:
                gx, gy = panel_potential_gradient(px, py, *ext[side], *finish[side],
                                                  safety_radius)
                forward = settings.k3 * (gx * tx + gy * ty)
                away = settings.k3 * (gx * inward[0] + gy * inward[1])
                worst = min(worst, forward)
                if forward < -1e-9 or away < -1e-9:
                    raise TubeError(
                        f"quadrangle {c // 2 + 1}: {('left', 'right')[side]} panel extended "
                        f"by {settings.panel_extension:g} m violates DirL2/DirR2 at "
                        f"({px:.6g}, {py:.6g}): forward {forward:.3g}, away {away:.3g} m/s; "
                        f"raise panel_extension")
    return worst

