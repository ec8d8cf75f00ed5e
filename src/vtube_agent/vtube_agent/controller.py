"""The paper's distributed swarm controller with its switching logic (pure numpy, no ROS).

Room: layer 1, pure maths. A node calls :func:`velocity_command` with the agent's own
position and the positions of the others; the batch simulator calls
:func:`swarm_velocities` for all agents at once. Both run the same per-pair and per-agent
arithmetic in the same order, so they agree exactly.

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
from scipy.spatial import cKDTree
from vtube_msgs_py.tube import Tube, rot90_cw

from vtube_agent.barrier import MIN_DISTANCE, avoidance_gain, barrier, panel_potential_gradient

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
    eps_0: float = 1e-3
    law: str = "modified"
    panel_extension: float = 100.0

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


@dataclass(frozen=True)
class _Geometry:
    """Per-trapezoid arrays for the switching logic; trapezoid k = 2 (q - 1) + {0: T_Qq,i,
    1: T_Qq,b}. An empty bottom trapezoid (straight joint) repeats the inscribed one."""

    t: np.ndarray  # (2N, 2) forward unit normal of the trapezoid
    u: np.ndarray  # (2N, 2) lateral unit vector pointing right
    lat_l: np.ndarray  # (2N, 2): u . p_l(s) = lat_l[0] + lat_l[1] s
    lat_r: np.ndarray  # (2N, 2): u . p_r(s) = lat_r[0] + lat_r[1] s
    margin: np.ndarray  # (2N,) revised safety radius used on it [m]
    finish: np.ndarray  # (2N, 2, 2) finishing vertices (fl, fr) [m]
    start: np.ndarray  # (2N, 2, 2) start vertices (sl, sr) [m]
    inscribed_offset: np.ndarray  # (N,) t_c,q . p'_s,q
    t_last: np.ndarray  # (2,) t_c,N
    finish_offset: float  # t_c,N . p_f


@lru_cache(maxsize=16)
def _geometry(tube: Tube, safety_radius: float) -> _Geometry:
    n = tube.n_quads
    inscribed_margin, bottom_margin = tube.switching_margins(safety_radius)
    rows = []
    for q in range(1, n + 1):
        inscribed = tube.inscribed_trapezoid(q)
        bottom = tube.bottom_trapezoid(q)
        rows.append((inscribed, inscribed_margin[q - 1]))
        rows.append((bottom, bottom_margin[q - 1]) if bottom is not None else rows[-1])
    t = np.array([r[0].t_c for r in rows])
    u = rot90_cw(t)

    def lateral(points, legs):
        # p(s) = P + (s - t.P) / (t.d) d on the leg line through P with direction d.
        dirs = np.repeat(legs, 2, axis=0)
        beta = (u * dirs).sum(1) / (t * dirs).sum(1)
        alpha = (u * points).sum(1) - beta * (t * points).sum(1)
        return np.stack([alpha, beta], axis=1)

    finish = np.array([[r[0].fl, r[0].fr] for r in rows])
    return _Geometry(
        t=t,
        u=u,
        lat_l=lateral(finish[:, 0], tube.left_legs),
        lat_r=lateral(finish[:, 1], tube.right_legs),
        margin=np.array([r[1] for r in rows]),
        finish=finish,
        start=np.array([[r[0].sl, r[0].sr] for r in rows]),
        inscribed_offset=tube.inscribed_start_offset(),
        t_last=tube.forward_normals[-1].copy(),
        finish_offset=float(tube.forward_normals[-1] @ tube.left[-1]),
    )


def check_tube(tube: Tube, params: ControllerParams) -> None:
    """Check a tube against the controller: Theorem 2 (iii), and for the ``panel`` law the
    DirL2/DirR2 conditions for the chosen extended legs.

    Raises:
        vtube_msgs_py.tube.TubeError: the message names the quadrangle and values.
    """
    tube.check_clearance(params.safety_radius, params.avoidance_radius)
    if params.law == "panel":
        check_panel_directions(tube, params)


def check_panel_directions(tube: Tube, params: ControllerParams, samples: int = 15) -> float:
    """DirL2/DirR2: inside every trapezoid of the switching logic, at points at least
    ``r'_s`` from both legs, each panel's velocity contribution ``k3 grad(phi)`` must have a
    non-negative component along ``t_c`` and point away from its leg.

    Returns:
        The smallest forward component found [m/s].

    Raises:
        vtube_msgs_py.tube.TubeError: a sample point violates the conditions.
    """
    from vtube_msgs_py.tube import TubeError

    geo = _geometry(tube, params.safety_radius)
    worst = np.inf
    grid = np.linspace(0.0, 1.0, samples)
    for k in range(geo.t.shape[0]):
        (fl, fr), (sl, sr) = geo.finish[k], geo.start[k]
        if np.allclose(fl, sl) and np.allclose(fr, sr):
            continue
        a, b = np.meshgrid(grid, grid)
        left = sl + a.reshape(-1, 1) * (fl - sl)
        right = sr + a.reshape(-1, 1) * (fr - sr)
        pts = left + b.reshape(-1, 1) * (right - left)
        d_t, _ = _lateral_state(geo, np.full(len(pts), k), pts)
        pts = pts[d_t > geo.margin[k]]
        if not len(pts):
            continue
        for side, (vert, start) in (("left", (fl, sl)), ("right", (fr, sr))):
            contrib = params.k3 * panel_potential_gradient(
                pts, _extended_start(vert, start, params.panel_extension), vert,
                params.safety_radius)
            forward = contrib @ geo.t[k]
            inward = geo.u[k] if side == "left" else -geo.u[k]
            away = contrib @ inward
            worst = min(worst, float(forward.min()))
            if forward.min() < -1e-9 or away.min() < -1e-9:
                i = int(np.argmin(np.minimum(forward, away)))
                raise TubeError(
                    f"quadrangle {k // 2 + 1}: {side} panel extended by "
                    f"{params.panel_extension:g} m violates DirL2/DirR2 at "
                    f"({pts[i, 0]:.6g}, {pts[i, 1]:.6g}): forward {forward[i]:.3g}, "
                    f"away {away[i]:.3g}; raise panel_extension"
                )
    return worst


def _extended_start(vertex, start, extension):
    d = start - vertex
    return vertex + d * (1.0 + extension / np.sqrt((d * d).sum(axis=-1, keepdims=True)))


def _select(geo: _Geometry, tube: Tube, positions: np.ndarray, eps_0: float):
    """Trapezoid index k per agent (eq. switching) and the arrived mask."""
    q = tube.locate(positions, eps_0)
    arrived = q > tube.n_quads
    qi = np.minimum(q, tube.n_quads) - 1
    s = (positions * tube.forward_normals[qi + 1]).sum(axis=1)
    k = 2 * qi + (s < geo.inscribed_offset[qi])
    return k, arrived


def _lateral_state(geo: _Geometry, k: np.ndarray, positions: np.ndarray):
    """``d_t`` and ``sign(w)`` of each agent on its trapezoid (NOTES item 3)."""
    t, u = geo.t[k], geo.u[k]
    s = (positions * t).sum(axis=1)
    lat_l = geo.lat_l[k, 0] + geo.lat_l[k, 1] * s
    lat_r = geo.lat_r[k, 0] + geo.lat_r[k, 1] * s
    w = (positions * u).sum(axis=1) - 0.5 * (lat_l + lat_r)
    return 0.5 * (lat_r - lat_l) - np.abs(w), np.sign(w)


def _pair_terms(params: ControllerParams, offsets: np.ndarray, owner: np.ndarray, m: int):
    """Sum over neighbours of ``b_ij (p_i - p_j)`` per agent, in the order given.

    Args:
        offsets: ``(K, 2)`` ``p_i - p_j`` for K ordered pairs, grouped by owner i [m].
        owner: ``(K,)`` i of each pair.
        m: Number of agents.
    """
    r = np.sqrt(offsets[:, 0] * offsets[:, 0] + offsets[:, 1] * offsets[:, 1])
    b = avoidance_gain(r, params.safety_radius, params.avoidance_radius, params.k2,
                       params.eps_m, params.eps_s)
    # bincount adds sequentially in input order, the same for one agent or for all.
    return np.stack([np.bincount(owner, b * offsets[:, 0], minlength=m),
                     np.bincount(owner, b * offsets[:, 1], minlength=m)], axis=1)


def _commands(tube: Tube, params: ControllerParams, positions: np.ndarray,
              max_speeds: np.ndarray, k: np.ndarray, arrived: np.ndarray,
              avoidance: np.ndarray) -> np.ndarray:
    """Per-agent command from its trapezoid, its position and its avoidance sum."""
    geo = _geometry(tube, params.safety_radius)
    t = geo.t[k]
    if params.law == "modified":
        d_t, side = _lateral_state(geo, k, positions)
        margin = geo.margin[k]
        _, dv = barrier(d_t, margin, params.avoidance_radius, params.k3, params.eps_t,
                        params.eps_s)
        # -(I - P_t) c_i = dV_t/dd_t * sign(w) * u  (NOTES item 3); dV_t/dd_t <= 0.
        keep = (dv * side)[:, None] * geo.u[k]
        raw = max_speeds[:, None] * t + avoidance + keep
    else:
        fl, fr = geo.finish[k, 0], geo.finish[k, 1]
        sl, sr = geo.start[k, 0], geo.start[k, 1]
        # Line term towards the modified finishing line p'_fr = p_fr + (v_m / k1) t_c.
        e = params.k1 * ((positions - fr) * t).sum(axis=1) - max_speeds
        line = np.clip(e, -max_speeds, max_speeds)[:, None] * t
        keep = params.k3 * (
            panel_potential_gradient(positions, _extended_start(fl, sl, params.panel_extension),
                                     fl, params.safety_radius)
            + panel_potential_gradient(positions, _extended_start(fr, sr, params.panel_extension),
                                       fr, params.safety_radius))
        raw = -line + avoidance + keep
    raw = np.where(arrived[:, None], max_speeds[:, None] * geo.t_last, raw)
    norm = np.sqrt(raw[:, 0] * raw[:, 0] + raw[:, 1] * raw[:, 1])
    scale = np.where(norm > max_speeds, max_speeds / np.maximum(norm, MIN_DISTANCE), 1.0)
    return raw * scale[:, None]


def _check_finite(name: str, value: np.ndarray) -> None:
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{name}: non-finite value in {value.tolist()}")


def velocity_command(tube: Tube, params: ControllerParams, position, max_speed: float,
                     neighbour_positions) -> np.ndarray:
    """Distributed form: one agent's command from its own and the others' positions.

    Args:
        tube: The tube.
        params: Controller parameters.
        position: Own position ``(2,)`` [m].
        max_speed: Own ``v_m,i`` [m/s].
        neighbour_positions: Positions of the other agents ``(K, 2)`` [m], any order, any
            range (those out of range or arrived are ignored). No IDs are needed.

    Returns:
        Velocity command ``(2,)`` in the tube frame [m/s].
    """
    p = np.asarray(position, dtype=float).reshape(1, 2)
    others = np.asarray(neighbour_positions, dtype=float).reshape(-1, 2)
    _check_finite("position", p)
    _check_finite("neighbour_positions", others)
    vm = np.array([float(max_speed)])
    if not vm[0] > 0:
        raise ValueError(f"max_speed: must be > 0, got {max_speed!r}")
    geo = _geometry(tube, params.safety_radius)
    k, arrived = _select(geo, tube, np.vstack([p, others]), params.eps_0)
    avoidance = np.zeros((1, 2))
    if not arrived[0] and len(others):
        offsets = p - others
        reach = params.avoidance_radius + params.safety_radius
        near = ~arrived[1:] & ((offsets * offsets).sum(axis=1) < reach * reach)
        avoidance = _pair_terms(params, offsets[near], np.zeros(int(near.sum()), int), 1)
    return _commands(tube, params, p, vm, k[:1], arrived[:1], avoidance)[0]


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
            keeps this sticky); ORed with the arrival test on the positions.

    Returns:
        ``(M, 2)`` velocity commands [m/s].
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    _check_finite("positions", p)
    m = p.shape[0]
    vm = np.broadcast_to(np.asarray(max_speeds, dtype=float), (m,))
    if m and not np.all(vm > 0):
        raise ValueError(f"max_speeds: must all be > 0, got {vm.tolist()}")
    geo = _geometry(tube, params.safety_radius)
    k, done = _select(geo, tube, p, params.eps_0)
    if arrived is not None:
        done = done | np.asarray(arrived, dtype=bool)
    i, j = neighbour_pairs(p, params.avoidance_radius + params.safety_radius, ~done)
    avoidance = _pair_terms(params, p[i] - p[j], i, m)
    return _commands(tube, params, p, vm, k, done, avoidance)


def neighbour_pairs(positions: np.ndarray, reach: float, active: np.ndarray):
    """Ordered pairs ``(i, j)``, i != j, both active, ``|p_i - p_j| < reach``, sorted by
    i then j. Dense for few agents, ``scipy.spatial.cKDTree`` beyond that.

    Returns:
        ``(i, j)`` int arrays.
    """
    m = positions.shape[0]
    if m <= DENSE_NEIGHBOUR_LIMIT:
        d = positions[:, None, :] - positions[None, :, :]
        near = (d * d).sum(axis=2) < reach * reach
        near &= active[:, None] & active[None, :]
        np.fill_diagonal(near, False)
        return np.nonzero(near)
    idx = np.flatnonzero(active)
    pairs = cKDTree(positions[idx]).query_pairs(reach, output_type="ndarray")
    if not len(pairs):
        return np.zeros(0, int), np.zeros(0, int)
    a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
    # query_pairs uses <= reach; keep the strict test of the dense path.
    dd = positions[a] - positions[b]
    keep = (dd * dd).sum(axis=1) < reach * reach
    a, b = a[keep], b[keep]
    i, j = np.concatenate([a, b]), np.concatenate([b, a])
    order = np.lexsort((j, i))
    return i[order], j[order]
