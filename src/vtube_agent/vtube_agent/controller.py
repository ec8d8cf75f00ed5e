"""The paper's distributed swarm controller with its switching logic (pure maths, no ROS).

Room: layer 1, pure maths. A node calls :func:`velocity_command` with the agent's own
position and the positions of the others; the batch simulator calls
:func:`swarm_velocities` for all agents at once. Both run the same compiled kernel (numba)
over the same pairs in the same order, so they agree exactly.

Laws (``ControllerParams.law``):

* ``"modified"``: eq. (controller2) on the trapezoid chosen by eq. (switching):
  ``v = sat(v_m t_c + sum_j b_ij (p_i - p_j) - (I - P_t) c_i, v_m)`` with the closed-form
  keeping term of NOTES item 3.
* ``"panel"``: eq. (controller1), the theoretical law, with the line term towards the
  modified finishing line and single-panel keeping terms ``V_tl = -k3 phi`` (sign fixed,
  NOTES item 1) on legs extended backwards by ``panel_extension``.

Arrival (Assumption 2, NOTES item 7): an agent past the finishing line (within ``eps_0``)
flies on at ``v_m t_c,N`` and every agent ignores it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from vtube_agent.barrier import MIN_DISTANCE, avoidance_gain, barrier, panel_potential_gradient
from vtube_msgs_py.tube import Tube, TubeError, rot90_cw

LAWS = ("modified", "panel")

#: Below this many agents, neighbours come from a dense distance matrix; above, a k-d tree.
DENSE_NEIGHBOUR_LIMIT = 48


@dataclass(frozen=True)
class ControllerParams:
    """Gains and radii of the controller; checked on construction.

    Attributes:
        safety_radius: ``r_s`` [m].
        avoidance_radius: ``r_a`` [m], greater than ``r_s``.
        k1: Line approaching gain of eq. (controller1) [1/s] (``panel`` law only).
        k2: Agent avoidance gain.
        k3: Tube keeping gain.
        eps_m: ``eps_m`` of ``V_m,ij``.
        eps_s: ``eps_s`` of ``s``.
        eps_t: ``eps_t`` of ``V_t,i``.
        eps_0: Arrival tolerance of Assumption 2 [m].
        law: ``"modified"`` (eq. controller2) or ``"panel"`` (eq. controller1).
        panel_extension: How far the panels extend behind each trapezoid's start vertices
            [m] (``panel`` law only; eqs. DirL1, DirR1).
    """

    safety_radius: float
    avoidance_radius: float
    k1: float = 1.0
    k2: float = 1.0
    k3: float = 1.0
    eps_m: float = 1e-6
    eps_s: float = 1e-6
    eps_t: float = 1e-6
    eps_0: float = 0.0
    law: str = "modified"
    panel_extension: float = 1.0e6

    def __post_init__(self):
        for name in ("safety_radius", "avoidance_radius", "k1", "k2", "k3", "eps_m", "eps_s",
                     "eps_t", "panel_extension"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f"controller.{name}: must be a number, got {value!r}")
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"controller.{name}: must be finite and > 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not np.isfinite(self.eps_0) or self.eps_0 < 0:
            raise ValueError(f"controller.eps_0: must be finite and >= 0, got {self.eps_0!r}")
        object.__setattr__(self, "eps_0", float(self.eps_0))
        if self.avoidance_radius <= self.safety_radius:
            raise ValueError(
                f"controller: avoidance_radius ({self.avoidance_radius}) must be greater than "
                f"safety_radius ({self.safety_radius})"
            )
        if self.eps_s >= 0.5:
            raise ValueError(f"controller.eps_s: must be < 0.5, got {self.eps_s!r}")
        if self.law not in LAWS:
            raise ValueError(f"controller.law: must be one of {LAWS}, got {self.law!r}")

    @classmethod
    def from_settings(cls, safety_radius: float, avoidance_radius: float,
                      settings: dict | None = None) -> ControllerParams:
        """Parameters from radii and a ``controller`` mapping of a scenario file."""
        unknown = sorted(set(settings or {}) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"controller: unknown setting {unknown[0]!r}")
        return cls(safety_radius, avoidance_radius, **(settings or {}))




@dataclass(frozen=True)
class _Geometry:
    """Arrays for the switching logic. Trapezoid k = 2 (q - 1) + 0 is ``T_Qq,i`` and
    k = 2 (q - 1) + 1 is ``T_Qq,b``; an empty bottom trapezoid (straight joint, Proposition
    2) repeats the inscribed one."""

    t: np.ndarray  # (2N, 2) forward unit normal of trapezoid k
    u: np.ndarray  # (2N, 2) lateral unit vector pointing right
    lat: np.ndarray  # (2N, 4): u.p_l(s) = lat[0] + lat[1] s, u.p_r(s) = lat[2] + lat[3] s
    margin: np.ndarray  # (2N,) revised safety radius used on trapezoid k [m]
    outer: np.ndarray  # (2N,) outer knot of sigma_t on trapezoid k [m]
    panels: np.ndarray  # (2N, 2, 2, 2): [side l/r][extended start, finishing vertex] [m]
    start: np.ndarray  # (2N, 2, 2): start vertices [side l/r] [m]
    halfplanes: np.ndarray  # (N, 4, 3): n_x, n_y, c with n.p - c >= 0 inside Q_q
    sections: np.ndarray  # (N+1, 3): t_c,q and t_c,q . p_fl,q
    inscribed_offset: np.ndarray  # (N,) t_c,q . p'_s,q


@lru_cache(maxsize=16)
def _geometry(tube: Tube, safety_radius: float, avoidance_radius: float,
              panel_extension: float) -> _Geometry:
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
    normals, offsets = tube.halfplanes
    sec_t = tube.forward_normals
    return _Geometry(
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
        halfplanes=np.concatenate([normals, offsets[..., None]], axis=2),
        sections=np.column_stack([sec_t, (sec_t * tube.left).sum(1)]),
        inscribed_offset=tube.inscribed_start_offset(),
    )


def _geo(tube: Tube, params: ControllerParams) -> _Geometry:
    return _geometry(tube, params.safety_radius, params.avoidance_radius,
                     params.panel_extension)


@njit(cache=True)
def _select(pos, halfplanes, sections, inscribed_offset, eps_0):
    """Trapezoid index of each agent (eq. switching) and whether it has arrived.

    The quadrangle is the one whose half-planes the point violates least (the containing
    one for a point in the tube), as in ``Tube.locate``.
    """
    m, n = pos.shape[0], halfplanes.shape[0]
    k = np.empty(m, np.int64)
    arrived = np.empty(m, np.bool_)
    for a in range(m):
        px, py = pos[a, 0], pos[a, 1]
        best, qi = np.inf, 0
        for q in range(n):
            worst = -np.inf
            for e in range(4):
                v = halfplanes[q, e, 2] - (halfplanes[q, e, 0] * px + halfplanes[q, e, 1] * py)
                worst = max(worst, v)
            if worst < best:
                best, qi = worst, q
        ahead = sections[n, 0] * px + sections[n, 1] * py - sections[n, 2]
        arrived[a] = qi == n - 1 and ahead >= -eps_0
        s = sections[qi + 1, 0] * px + sections[qi + 1, 1] * py
        k[a] = 2 * qi + (1 if s < inscribed_offset[qi] else 0)
    return k, arrived


@njit(cache=True)
def _dense_pairs(pos, reach, active, rows):
    """Ordered pairs (i, j), i < rows, i != j, both active, closer than reach; by i, then j."""
    m = pos.shape[0]
    pi = np.empty(rows * m, np.int64)
    pj = np.empty(rows * m, np.int64)
    count = 0
    r2 = reach * reach
    for i in range(rows):
        if not active[i]:
            continue
        for j in range(m):
            if j == i or not active[j]:
                continue
            dx, dy = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
            if dx * dx + dy * dy < r2:
                pi[count], pj[count] = i, j
                count += 1
    return pi[:count], pj[:count]


@njit(cache=True)
def _commands(pos, vm, k, arrived, pair_i, pair_j, rows, t, u, lat, margin, outer, panels,
              t_last, r_s, r_a, k1, k2, k3, eps_m, eps_s, eps_t, panel_law):
    """Commands of agents 0..rows-1. Pairs are summed in the order given."""
    out = np.zeros((rows, 2))
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        if i >= rows:
            continue
        dx, dy = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
        b = avoidance_gain(np.sqrt(dx * dx + dy * dy), r_s, r_a, k2, eps_m, eps_s)
        out[i, 0] += b * dx
        out[i, 1] += b * dy
    for a in range(rows):
        px, py, v_max = pos[a, 0], pos[a, 1], vm[a]
        if arrived[a]:
            # Removed from the tube (NOTES item 7): fly on along t_c,N.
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
            # -(I - P_t) c_i = dV_t/dd_t sign(w) u (NOTES item 3); dV_t/dd_t <= 0.
            side = 1.0 if w > 0.0 else (-1.0 if w < 0.0 else 0.0)
            out[a, 0] += v_max * tx + dv * side * ux
            out[a, 1] += v_max * ty + dv * side * uy
        else:
            # Eq. (controller1): v = -sat(P_t sat(k1 p~'_l) - sum_j b_ij p~_ij + dV_tl + dV_tr)
            # with V_t = -k3 phi (NOTES item 1) and the modified finishing line p_fr + v_m/k1 t_c.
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
        norm = np.sqrt(out[a, 0] * out[a, 0] + out[a, 1] * out[a, 1])
        if norm > v_max:
            out[a, 0] *= v_max / norm
            out[a, 1] *= v_max / norm
    return out


def _run(tube, params, pos, vm, k, arrived, pair_i, pair_j, rows):
    geo = _geo(tube, params)
    return _commands(pos, vm, k, arrived, pair_i, pair_j, rows, geo.t, geo.u, geo.lat,
                     geo.margin, geo.outer, geo.panels, geo.sections[-1, :2].copy(),
                     params.safety_radius, params.avoidance_radius, params.k1, params.k2,
                     params.k3, params.eps_m, params.eps_s, params.eps_t,
                     params.law == "panel")


def _as_points(name: str, value) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: non-finite value in {arr.tolist()}")
    return arr


def select_trapezoids(tube: Tube, params: ControllerParams, positions):
    """Eq. (switching) for each position ``(M, 2)``.

    Returns:
        ``(quadrangle, bottom, arrived)``: quadrangle q (1..N) whose trapezoids apply,
        whether the bottom trapezoid ``T_Qq,b`` (else ``T_Qq,i``) is used, and arrival.
    """
    geo = _geo(tube, params)
    k, arrived = _select(_as_points("positions", positions), geo.halfplanes, geo.sections,
                         geo.inscribed_offset, params.eps_0)
    return k // 2 + 1, (k % 2 == 1) & (tube.bottom_trapezoids_present[k // 2]), arrived


def velocity_command(tube: Tube, params: ControllerParams, position, max_speed: float,
                     neighbour_positions) -> np.ndarray:
    """Distributed form: one agent's command from its own and the others' positions.

    Args:
        tube: The tube.
        params: Controller parameters.
        position: Own position ``(2,)`` [m].
        max_speed: Own ``v_m,i`` [m/s].
        neighbour_positions: Positions of the other agents ``(K, 2)`` [m], any order and
            range (those beyond ``r_a + r_s`` or arrived are ignored). No IDs are needed.

    Returns:
        Velocity command ``(2,)`` in the tube frame [m/s].
    """
    pos = np.vstack([_as_points("position", position),
                     _as_points("neighbour_positions", neighbour_positions)])
    if not float(max_speed) > 0:
        raise ValueError(f"max_speed: must be > 0, got {max_speed!r}")
    geo = _geo(tube, params)
    k, arrived = _select(pos, geo.halfplanes, geo.sections, geo.inscribed_offset, params.eps_0)
    pair_i, pair_j = _dense_pairs(pos, params.avoidance_radius + params.safety_radius,
                                  ~arrived, 1)
    vm = np.array([float(max_speed)])
    return _run(tube, params, pos, vm, k, arrived, pair_i, pair_j, 1)[0]


def swarm_velocities(tube: Tube, params: ControllerParams, positions, max_speeds,
                     arrived=None) -> np.ndarray:
    """Vectorised form: every agent's command at once, identical to
    :func:`velocity_command` called for each agent with all the others as neighbours.

    Args:
        tube: The tube.
        params: Controller parameters.
        positions: ``(M, 2)`` [m].
        max_speeds: ``(M,)`` or a scalar [m/s].
        arrived: Optional ``(M,)`` bool of agents already known to have arrived (a simulator
            keeps arrival sticky); ORed with the arrival test on the positions.

    Returns:
        ``(M, 2)`` velocity commands [m/s].
    """
    pos = _as_points("positions", positions)
    m = pos.shape[0]
    vm = np.ascontiguousarray(np.broadcast_to(np.asarray(max_speeds, dtype=float), (m,)))
    if not np.all(vm > 0):
        raise ValueError(f"max_speeds: must all be > 0, got {vm.tolist()}")
    geo = _geo(tube, params)
    k, done = _select(pos, geo.halfplanes, geo.sections, geo.inscribed_offset, params.eps_0)
    if arrived is not None:
        done |= np.asarray(arrived, dtype=bool)
    pair_i, pair_j = neighbour_pairs(pos, params.avoidance_radius + params.safety_radius, ~done)
    return _run(tube, params, pos, vm, k, done, pair_i, pair_j, m)


def neighbour_pairs(positions: np.ndarray, reach: float, active: np.ndarray):
    """Ordered pairs ``(i, j)``, i != j, both active, ``|p_i - p_j| < reach`` [m], sorted by
    i then j: a dense scan for few agents, ``scipy.spatial.cKDTree`` beyond that."""
    m = positions.shape[0]
    if m <= DENSE_NEIGHBOUR_LIMIT:
        return _dense_pairs(positions, reach, active, m)
    idx = np.flatnonzero(active)
    pairs = cKDTree(positions[idx]).query_pairs(reach, output_type="ndarray")
    a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
    dd = positions[a] - positions[b]
    keep = dd[:, 0] * dd[:, 0] + dd[:, 1] * dd[:, 1] < reach * reach  # strict, as dense
    a, b = a[keep], b[keep]
    i, j = np.concatenate([a, b]), np.concatenate([b, a])
    order = np.lexsort((j, i))
    return i[order], j[order]


def check_tube(tube: Tube, params: ControllerParams) -> None:
    """Check a tube against the controller: Theorem 2 (iii), the knots of ``sigma_t``, and
    for the ``panel`` law DirL2/DirR2 for the chosen extended legs.

    Raises:
        vtube_msgs_py.tube.TubeError: naming the quadrangle and the values.
    """
    tube.check_clearance(params.safety_radius, params.avoidance_radius)
    if params.law == "panel":
        check_panel_directions(tube, params)


def check_panel_directions(tube: Tube, params: ControllerParams, samples: int = 15) -> float:
    """DirL2/DirR2: in every trapezoid of the switching logic, at sample points farther than
    ``r'_s`` from both legs (where agents are kept), each panel's velocity contribution
    ``k3 grad(phi)`` has a non-negative component along ``t_c`` and points away from its leg.

    Returns:
        The smallest forward component found [m/s].

    Raises:
        vtube_msgs_py.tube.TubeError: a sample point violates the conditions.
    """
    geo = _geo(tube, params)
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
                                                  params.safety_radius)
                forward = params.k3 * (gx * tx + gy * ty)
                away = params.k3 * (gx * inward[0] + gy * inward[1])
                worst = min(worst, forward)
                if forward < -1e-9 or away < -1e-9:
                    raise TubeError(
                        f"quadrangle {c // 2 + 1}: {('left', 'right')[side]} panel extended "
                        f"by {params.panel_extension:g} m violates DirL2/DirR2 at "
                        f"({px:.6g}, {py:.6g}): forward {forward:.3g}, away {away:.3g} m/s; "
                        f"raise panel_extension")
    return worst
