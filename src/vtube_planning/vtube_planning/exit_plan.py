"""The exit area around the goal: where a planned swarm ends up (pure maths: numpy, scipy;
no ROS).

Room: layer 2 of the planner (``vtube_planning.planner`` calls it with a tube planned to the
goal; the tube server does the same on a live map). Given that tube, :func:`exit_around`
finds the tube's end and its exit area together:

* **Where the tube ends.** At the goal, or up to ``reach`` before it on the last straight
  (every ``r_a``): the last section is moved back, perpendicular to the way, its ends on the
  last quadrangle's legs, so the shorter quadrangle lies inside the planned one (free and
  convex as it was). Theorem 2 (iii) is checked again for it.
* **The area's shapes.** A rectangle past the finishing line: its near edge on the line's
  straight line, running on ``e_l`` and ``e_r`` beyond the line's ends (``EXTENSIONS``,
  units of ``r_a``), ``2 r_a m`` deep (``ROWS``: room for ``m`` rows of slots). With the
  tube ending before the goal, the area holds the goal. (Trapezoids widening away from the
  line were tried: see docs/planning.md.)
* **Which one.** Of the free areas that hold a slot for every agent (the default grid,
  ``2 r_a`` apart, ``r_a`` inside every edge, in fill order), the one whose agents
  end up nearest the goal: least largest distance from the goal to a slot in use, then
  the tube's longest end, then the smallest area.
* **Free, fast.** An area is free where no blocked cell's centre lies within half a cell's
  diagonal of it (``occupancy.quad_is_free``, which the chosen one passes as well). The
  whole family is checked at once: for each depth, which blocked cells each left edge
  leaves inside and which each right edge does; a blocked cell inside both spoils the
  pair (one matrix product). Only the blocked cells on the edge of free space count (an
  area holding free cells and a blocked one holds a blocked one next to a free one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from vtube_msgs_py.exit_area import ExitArea, distance_from_line, make_exit_area
from vtube_msgs_py.tube import Tube, TubeError
from vtube_planning.occupancy import OccupancyMap, quad_is_free

#: How far before the goal the tube may end [m] (the default of ``vtube-plan --exit-reach``).
REACH = 3.0
#: Rows of slots an area may hold, its depth ``2 r_a`` per row.
ROWS = range(1, 13)
#: How far the area's near edge runs on past each end of the finishing line [r_a].
EXTENSIONS = range(0, 13)
#: Areas validated in order of preference before giving up on the rest.
TRIES = 50


@dataclass(frozen=True)
class Ending:
    """Where a planned flight ends.

    Attributes:
        tube: The tube, its last section moved back by ``cut``.
        exit_area: Its exit area.
        polygon: The area as a quadrangle ``(4, 2)`` [m] (what a scenario's ``exit:`` holds).
        cut: How far before the goal the tube ends [m].
        farthest: The largest distance from the goal to a slot in use [m].
    """

    tube: Tube
    exit_area: ExitArea
    polygon: np.ndarray
    cut: float
    farthest: float


def exit_around(occ: OccupancyMap, tube: Tube, goal, n_agents: int, safety_radius: float,
                avoidance_radius: float, reach: float = REACH) -> Ending | None:
    """The end of ``tube`` (planned to ``goal``, its last section through it) and an exit
    area that holds ``n_agents`` slots, nearest the goal (see the module); None if no
    area of the family is free within ``reach`` [m]."""
    r_a = avoidance_radius
    goal = np.asarray(goal, float)
    edges = _edge_cells(occ)
    tubes: list = []
    found: list = []
    for cut in np.arange(0.0, reach + 1e-9, r_a):
        ended = _cut(tube, goal, cut, r_a)
        if ended is None:
            break
        try:
            ended.check_clearance(safety_radius, avoidance_radius)
        except TubeError:
            continue
        c = _candidates(occ, edges, ended, goal, n_agents, r_a)
        found.append(np.column_stack([c, np.full(len(c), cut), np.full(len(c), len(tubes))]))
        tubes.append(ended)
    if not found:
        return None
    table = np.concatenate(found)  # farthest, size, depth, e_l, e_r, cut, tube
    order = np.lexsort((table[:, 1], -table[:, 5], np.round(table[:, 0], 6)))
    for farthest, _, depth, el, er, cut, k in table[order[:TRIES]]:
        ended = tubes[int(k)]
        polygon = _polygon(ended, depth, el, er)
        try:
            area = make_exit_area(ended, polygon, avoidance_radius=r_a, n_agents=n_agents)
        except TubeError:
            continue  # over the tube (a turn back), or fewer slots than counted
        if quad_is_free(occ, polygon):
            return Ending(ended, area, polygon, float(cut), float(farthest))
    return None


def _cut(tube: Tube, goal: np.ndarray, cut: float, r_a: float) -> Tube | None:
    """``tube`` with its last section moved ``cut`` [m] back from the goal along the last
    quadrangle's heading, its ends on that quadrangle's legs; None where the last
    quadrangle would keep less than ``r_a`` of either leg."""
    if cut == 0.0:
        return tube
    t = tube.forward_normals[-1]
    p = goal - cut * t
    left, right = tube.left.copy(), tube.right.copy()
    for side in (left, right):
        a, b = side[-2], side[-1]
        mu = ((p - a) @ t) / ((b - a) @ t)
        side[-1] = np.round(a + mu * (b - a), 6)  # as a scenario writes it
        if (side[-1] - a) @ t < r_a:
            return None
    return Tube(left, right, tube.frame_id)


def _edge_cells(occ: OccupancyMap) -> np.ndarray:
    """Centres ``(K, 2)`` in the world [m] of the blocked cells next to a free one."""
    free = ~occ.blocked
    edge = occ.blocked & ndimage.binary_dilation(free, structure=np.ones((3, 3), bool))
    rows, cols = np.nonzero(edge)
    local = (np.stack([cols, rows], axis=1) + 0.5) * occ.resolution
    return occ.to_world(local)


def _candidates(occ, edges, tube: Tube, goal, n: int, r_a: float) -> np.ndarray:
    """``(K, 5)``: ``farthest, size, depth, e_l, e_r`` [m, m^2, m, m, m] of every free area
    of the family, on the map, past the finishing line of ``tube``, that holds ``n`` slots
    (``farthest``: see :func:`_slots_in_use`)."""
    fl, fr = tube.left[-1], tube.right[-1]
    t = tube.forward_normals[-1]
    u = np.array([t[1], -t[0]])  # to the right, from fl to fr
    width = float((fr - fl) @ u)
    g = np.array([(goal - fl) @ u, (goal - fl) @ t])
    pad = math.sqrt(0.5) * occ.resolution
    e = np.array(EXTENSIONS, float) * r_a
    far = max(ROWS) * 2 * r_a
    rel = np.stack([(edges - fl) @ u, (edges - fl) @ t], axis=1)
    rel = rel[(rel[:, 1] >= -pad) & (rel[:, 1] <= far + pad) & (rel[:, 0] >= -e.max() - pad)
              & (rel[:, 0] <= width + e.max() + pad)]
    corners = occ.to_world(np.array([[0, 0], [occ.shape[1], 0], [occ.shape[1], occ.shape[0]],
                                     [0, occ.shape[0]]]) * occ.resolution)
    el, er = (x.ravel() for x in np.meshgrid(e, e, indexing="ij"))
    across = width + el + er
    per_row = np.floor((across - 2 * r_a) / (2 * r_a) + 1e-6).astype(int) + 1
    out = []
    for rows in ROWS:
        depth = 2 * r_a * rows
        band = rel[rel[:, 1] <= depth + pad, 0]
        # Which blocked cells each left edge and each right edge leaves inside.
        inside_l = (band[:, None] >= -e - pad).astype(np.float32)
        inside_r = (band[:, None] <= width + e + pad).astype(np.float32)
        free = ((inside_l.T @ inside_r) < 0.5).ravel()
        free &= _on_map(corners, fl, u, t, depth, -el, width + er, pad)
        ok = free & (per_row * rows >= n)
        if not ok.any():
            continue
        farthest = _slots_in_use(per_row[ok], -el[ok], width + er[ok], rows, width, g, n,
                                 r_a)
        out.append(np.column_stack([farthest, depth * across[ok], np.full(ok.sum(), depth),
                                    el[ok], er[ok]]))
    return np.concatenate(out) if out else np.zeros((0, 5))


def _on_map(corners, fl, u, t, depth, lo, hi, pad) -> np.ndarray:
    """Whether each area, across from ``lo`` to ``hi`` [m] (from the line's left end along
    ``u``) and ``depth`` deep, grown by ``pad``, lies within the map's rectangle
    ``corners`` (counter-clockwise, world) [m]."""
    side = np.roll(corners, -1, axis=0) - corners
    inward = np.stack([-side[:, 1], side[:, 0]], axis=1)
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    offset = (inward * corners).sum(axis=1) + pad
    ok = np.ones(len(lo), bool)
    for across in (lo, hi):
        for deep in (0.0, depth):
            points = fl + across[:, None] * u + deep * t
            ok &= ((points @ inward.T) >= offset - 1e-9).all(axis=1)
    return ok


def _slots_in_use(per_row, lo, hi, rows, width, g, n, r_a) -> np.ndarray:
    """For each area (across from ``lo`` to ``hi`` [m], ``rows`` rows of ``per_row`` slots,
    as ``exit_area.grid_slots`` lays them): the largest distance from ``g`` (area
    coordinates: across from the line's left end, along ``t``) to the first ``n`` slots in
    fill order (``exit_area.fill_order``; the line ``width`` [m] across) [m]."""
    cols = int(per_row.max())
    j = np.arange(cols)
    across = (0.5 * (lo + hi) - (per_row - 1) * r_a)[:, None] + 2 * r_a * j  # (C, cols)
    real = j[None, :] < per_row[:, None]
    across = np.repeat(across[:, None, :], rows, axis=1)  # (C, rows, cols)
    depth = np.broadcast_to((r_a * (2 * np.arange(rows) + 1))[None, :, None], across.shape)
    far = np.where(real[:, None, :], np.round(distance_from_line(depth, across, width), 9),
                   -np.inf).reshape(len(lo), -1)
    across, depth = across.reshape(len(lo), -1), depth.reshape(len(lo), -1)
    # Farthest first, then left to right: a stable sort by the second key, then the first.
    order = np.argsort(across, axis=1, kind="stable")
    order = np.take_along_axis(order, np.argsort(-np.take_along_axis(far, order, axis=1),
                                                 axis=1, kind="stable"), axis=1)[:, :n]
    du = np.take_along_axis(across, order, axis=1) - g[0]
    dt = np.take_along_axis(depth, order, axis=1) - g[1]
    return np.hypot(du, dt).max(axis=1)


def _polygon(tube: Tube, depth, el, er) -> np.ndarray:
    """The area's rectangle ``(4, 2)`` [m] past the finishing line of ``tube``,
    counter-clockwise from the near edge's left end (its shape as :func:`_candidates`)."""
    fl, fr = tube.left[-1], tube.right[-1]
    t = tube.forward_normals[-1]
    u = np.array([t[1], -t[0]])
    width = float((fr - fl) @ u)
    return np.array([fl - el * u, fl + (width + er) * u, fl + (width + er) * u + depth * t,
                     fl - el * u + depth * t])
