"""Plan a connected quadrangle tube through an occupancy map: a scenario that
``vtube-batch`` and ``vtube-launch`` run as it is (:func:`plan`; the command line is
``vtube-plan``, ``vtube_analysis.plan_cli``, which also draws it; the tube server plans on a
map with :func:`plan_tube` and :func:`plan_end`).

Room: pure maths (numpy, scipy; no ROS). The steps, each a function below:

1. ``clearance_map``: every free cell's distance to the nearest blocked cell or the map's
   edge, made conservative by a cell's diagonal (so the value holds for every point of the
   cell, against every point of the blocked cell).
2. ``shortest_path``: Dijkstra (``scipy.sparse.csgraph``) on the 8-connected grid of cells
   whose clearance is at least the half-width the tube needs (``r_a``), with a step cost of
   ``1 + NARROW_PENALTY r_a / clearance``, so the path keeps to the middle of open space.
   Without a path, ``bottleneck`` finds the widest route's narrowest point, and the error
   says where it is and how wide, against ``2 r_a``.
3. ``simplify``: as few straight segments as keep the path's room: a segment is kept while
   each of its points keeps ``KEEP`` of the clearance of the path point it stands for (and
   ``r_a``), and no point of the path in between is narrower than ``KEEP`` times the
   segment's ends: so a door (a bottleneck between wide spaces) ends a segment.
4. ``build_tube``: one section per waypoint (perpendicular at the ends, on the bisector at
   turns), each first as wide as the clearance at its waypoint, then narrowed
   (``NARROWING``) while a quadrangle of it is not convex or overlaps a blocked cell
   (``quad_is_free``: no blocked cell centre within half a cell diagonal of it). So
   quadrangles are trapezoids, wide in rooms and narrow at doors. Where Theorem 2 (iii)
   has no margin (a sharp turn raises the revised safety radius), ``_refine`` adds the
   path's midpoints as waypoints there, and the tube is built again.
5. ``place_agents``: the start line passes through the start and the finishing line through
   the goal; N agents stand on a grid ``SPACING`` times ``2 r_s`` apart in the first
   quadrangle, the back row ``r_a`` ahead of the start line (the entry is a wall whose
   barrier starts at ``r_a``).
6. ``plan_end``: the tube's end and its exit area around the goal, obstacle-free, with a
   parking slot for every agent, where the agents end up nearest the goal; the tube may
   end up to ``--exit-reach`` before the goal, the area then holding it
   (``vtube_planning.exit_plan``). Without room there, the error names the nearest goal on
   the way that has room.

The result is checked as any scenario is (``scenario_from_dict``: the tube, Assumption 1)
and against Theorem 2 (iii) (``Tube.check_clearance``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from vtube_msgs_py.scenario import Scenario, ScenarioError, scenario_from_dict
from vtube_msgs_py.tube import Tube, TubeError
from vtube_planning.exit_plan import REACH, Ending, exit_around
from vtube_planning.occupancy import OccupancyMap, quad_is_free

#: Extra cost per metre at the needed clearance (relative to a metre in open space).
NARROW_PENALTY = 2.0
#: A simplified segment keeps at least this fraction of the path's clearance.
KEEP = 0.7
#: Start grid spacing, in units of 2 r_s (the paper's simulation: 1.05).
SPACING = 1.25
#: Rounds of adding waypoints where Theorem 2 (iii) has no margin.
MAX_REFINE = 8
#: Sections are narrowed by this factor while a quadrangle is not convex.
NARROWING = 0.85


class PlanError(ValueError):
    """Planning failed; the message says what, where and by how much."""


@dataclass(frozen=True)
class Plan:
    """A planned tube and its scenario.

    Attributes:
        scenario: The scenario as a dict (what ``--out`` writes).
        path: ``(K, 2)`` the grid path, world [m].
        waypoints: ``(S, 2)`` the simplified path (one per section) [m].
        half_widths: ``(S,)`` [m].
        length: Path length from the first section to the goal [m].
        seconds: Planning time [s].
    """

    scenario: dict
    path: np.ndarray
    waypoints: np.ndarray
    half_widths: np.ndarray
    length: float
    seconds: float


def clearance_map(occ: OccupancyMap) -> np.ndarray:
    """``(rows, cols)`` [m]: for every free cell, a distance from any of its points to the
    nearest blocked cell or the map's edge (0 on blocked cells)."""
    free = np.pad(~occ.blocked, 1, constant_values=False)
    d = ndimage.distance_transform_edt(free)[1:-1, 1:-1] * occ.resolution
    return np.maximum(d - math.sqrt(2.0) * occ.resolution, 0.0) * ~occ.blocked


def _grid_graph(ok: np.ndarray, cost: np.ndarray):
    """The 8-connected graph of ``ok`` cells; an edge costs its length [cells] times the
    mean of its two cells' costs."""
    rows, cols = ok.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    src, dst, w = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r1, c0, c1 = rows - dr, max(0, -dc), cols - max(0, dc)
        a = (slice(0, r1), slice(c0, c1))
        b = (slice(dr, r1 + dr), slice(c0 + dc, c1 + dc))
        both = ok[a] & ok[b]
        src.append(index[a][both])
        dst.append(index[b][both])
        w.append(math.hypot(dr, dc) * 0.5 * (cost[a][both] + cost[b][both]))
    n = rows * cols
    return coo_matrix((np.concatenate(w), (np.concatenate(src), np.concatenate(dst))),
                      shape=(n, n)).tocsr()


def shortest_path(ok: np.ndarray, clearance: np.ndarray, need: float, start, goal):
    """Cells ``(K, 2)`` (row, col) from ``start`` to ``goal`` over ``ok`` cells, or None."""
    cost = 1.0 + NARROW_PENALTY * need / np.maximum(clearance, need)
    graph = _grid_graph(ok, cost)
    cols = ok.shape[1]
    s, g = start[0] * cols + start[1], goal[0] * cols + goal[1]
    dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return None
    cells = [g]
    while cells[-1] != s:
        cells.append(pred[cells[-1]])
    path = np.array(cells[::-1])
    return np.stack([path // cols, path % cols], axis=1)


def bottleneck(clearance: np.ndarray, start, goal) -> float:
    """The largest clearance ``c`` such that start and goal are joined by cells of clearance
    at least ``c`` (0 if they are not joined at all)."""
    values = np.unique(clearance[clearance > 0])
    lo, hi = -1, len(values) - 1
    while lo < hi:  # largest index whose threshold joins them
        mid = (lo + hi + 1) // 2
        labels, _ = ndimage.label(clearance >= values[mid], structure=np.ones((3, 3)))
        if labels[tuple(start)] and labels[tuple(start)] == labels[tuple(goal)]:
            lo = mid
        else:
            hi = mid - 1
    return float(values[lo]) if lo >= 0 else 0.0


def _cells_to_world(occ: OccupancyMap, cells: np.ndarray) -> np.ndarray:
    local = (cells[:, ::-1] + 0.5) * occ.resolution
    return occ.to_world(local)


def segment_clearance(occ: OccupancyMap, clearance: np.ndarray, a, b) -> float:
    """A clearance that holds at every point of the segment ``a b`` [m]."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(math.ceil(np.linalg.norm(b - a) / (0.5 * occ.resolution))) + 1)
    points = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    rows, cols = occ.cell_of(points)
    inside = occ.on_map(points)
    if not inside.all():
        return 0.0
    # Between samples a point is within a quarter cell of one.
    return max(float(clearance[rows, cols].min()) - 0.25 * occ.resolution, 0.0)


def simplify(occ: OccupancyMap, clearance: np.ndarray, path: np.ndarray,
             need: float) -> list[int]:
    """Indices into ``path`` of the waypoints: from each, the farthest point whose segment
    keeps the path's room (``_reach_ok``)."""
    cells = occ.cell_of(path)
    along = clearance[cells[0], cells[1]]
    keep, last = [0], len(path) - 1
    while keep[-1] < last:
        i = keep[-1]
        keep.append(_farthest(lambda j, i=i: _reach_ok(occ, clearance, path, along, i, j,
                                                       need), i, last))
    return keep


def _farthest(ok, i: int, last: int) -> int:
    """The largest ``j`` in ``(i, last]`` with ``ok(j)``, by doubling then bisection (``ok``
    is nearly monotone in ``j``); ``i + 1`` if there is none."""
    best, j, step = i + 1, i + 1, 1
    while ok(j):
        best = j
        if j == last:
            return last
        step *= 2
        j = min(last, i + step)
    lo, hi = best, j - 1  # ok(best), or best = i + 1; not ok(j)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if ok(mid):
            lo = mid
        else:
            hi = mid - 1
    return lo


def _reach_ok(occ, clearance, path, along, i, j, need) -> bool:
    narrowest = float(along[i:j + 1].min())
    if narrowest < KEEP * min(along[i], along[j]):
        return False  # a bottleneck inside: it ends a segment
    if segment_clearance(occ, clearance, path[i], path[j]) < need:
        return False
    # Room kept locally: each point of the chord against the path point it stands for.
    k = np.linspace(i, j, max(2, (j - i) // 2 + 1)).round().astype(int)
    chord = path[i] + (path[j] - path[i]) * ((k - i) / max(j - i, 1))[:, None]
    rows, cols = occ.cell_of(chord)
    return bool((clearance[rows, cols] >= KEEP * along[k] - occ.resolution).all())


def _unit(v):
    return v / np.linalg.norm(v)


def build_tube(occ: OccupancyMap, clearance: np.ndarray, points: np.ndarray, need: float):
    """Section headings and half-widths [rad, m] for waypoints ``(S, 2)``."""
    d = np.array([_unit(points[k + 1] - points[k]) for k in range(len(points) - 1)])
    headings = np.empty(len(points))
    headings[0] = math.atan2(d[0, 1], d[0, 0])
    headings[-1] = math.atan2(d[-1, 1], d[-1, 0])
    for k in range(1, len(points) - 1):
        b = d[k - 1] + d[k]
        if np.linalg.norm(b) < 1e-6:
            raise PlanError(f"the path turns back on itself at ({points[k][0]:.2f}, "
                            f"{points[k][1]:.2f})")
        headings[k] = math.atan2(b[1], b[0])
    rows, cols = occ.cell_of(points)
    widths = clearance[rows, cols].copy()
    for _ in range(400):
        left, right = _corners(points, headings, widths)
        bad = [q for q in range(len(points) - 1)
               if not _convex(np.array([right[q], right[q + 1], left[q + 1], left[q]]))
               or not quad_is_free(occ, np.array([right[q], right[q + 1], left[q + 1],
                                                  left[q]]))]
        if not bad:
            return headings, widths
        stuck = [q for q in bad if (widths[q:q + 2] <= need).all()]
        for q in bad:
            widths[q:q + 2] = np.maximum(widths[q:q + 2] * NARROWING, need)
        if stuck:
            k = stuck[0]
            raise PlanError(f"cannot fit a quadrangle of half-width r_a = {need:g} m at "
                            f"({points[k][0]:.2f}, {points[k][1]:.2f}) without touching an "
                            f"obstacle or folding at a turn")
    raise PlanError("cannot make every quadrangle convex and free of obstacles")


def _convex(quad: np.ndarray) -> bool:
    e = np.roll(quad, -1, axis=0) - quad
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    return bool((cross > 1e-9).all())


def _corners(points, headings, widths):
    n = np.stack([-np.sin(headings), np.cos(headings)], axis=1)
    return points + widths[:, None] * n, points - widths[:, None] * n


def place_agents(start, heading: float, widths: tuple[float, float], length: float, n: int,
                 r_s: float, r_a: float = 0.0) -> np.ndarray:
    """``(n, 2)`` [m]: rows across the tube ``SPACING * 2 r_s`` apart, the first
    ``max(1.2 r_s, r_a)`` ahead of the start line through ``start`` (clear of the entry's
    barrier), all in the first quadrangle: ``length`` long,
    its half-width going from ``widths[0]`` to ``widths[1]`` [m] (as the two sections'
    widths across the first straight); each row as wide as the quadrangle allows there.
    The front row first."""
    s = SPACING * 2.0 * r_s
    t = np.array([math.cos(heading), math.sin(heading)])
    across = np.array([-t[1], t[0]])
    out: list = []
    depth = max(1.2 * r_s, r_a)
    while len(out) < n:
        if depth + r_s > length:
            raise PlanError(f"{n} agents do not fit in the first quadrangle ({length:.2f} m "
                            f"long, {2 * min(widths):.2f} to {2 * max(widths):.2f} m wide, "
                            f"{len(out)} placed): move --start, or fly fewer agents")
        lam = (depth + r_s) / length  # the narrower end of the row's footprint
        half = min(widths[0] + (widths[1] - widths[0]) * lam, widths[0] + (widths[1] - widths[
            0]) * max(0.0, (depth - r_s) / length)) - 1.2 * r_s
        if half >= 0:
            cols = min(n - len(out), int(math.floor(2.0 * half / s)) + 1)
            for c in range(cols):
                out.append(np.asarray(start) + depth * t + (c - 0.5 * (cols - 1)) * s * across)
        depth += s
    return np.array(out[::-1])


def _check_point(occ: OccupancyMap, clearance, what: str, point, need: float):
    x, y = point
    if not occ.on_map(np.array([point]))[0]:
        w, h = occ.extent()
        raise PlanError(f"{what}: ({x:g}, {y:g}) is off the map ({w:g} m x {h:g} m from "
                        f"origin ({occ.origin[0]:g}, {occ.origin[1]:g}))")
    r, c = occ.cell_of(np.array([point]))
    if occ.blocked[r[0], c[0]]:
        raise PlanError(f"{what}: ({x:g}, {y:g}) is in an obstacle or unknown space")
    if clearance[r[0], c[0]] < need:
        raise PlanError(f"{what}: ({x:g}, {y:g}) is {clearance[r[0], c[0]]:.2f} m from an "
                        f"obstacle; the tube needs r_a = {need:g} m on each side")
    return int(r[0]), int(c[0])


@dataclass(frozen=True)
class PlannedTube:
    """A tube through a map, before any agent is placed in it.

    Attributes:
        path: ``(K, 2)`` the grid path [m].
        waypoints: ``(S, 2)`` the simplified path, one per section [m].
        headings: ``(S,)`` the sections' headings [rad].
        half_widths: ``(S,)`` [m].
        left, right: ``(S, 2)`` the tube's vertices [m].
    """

    path: np.ndarray
    waypoints: np.ndarray
    headings: np.ndarray
    half_widths: np.ndarray
    left: np.ndarray
    right: np.ndarray

    @property
    def length(self) -> float:
        """Length of the simplified path [m]."""
        return float(np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1).sum())


def plan_tube(occ: OccupancyMap, start, goal, safety_radius: float,
              avoidance_radius: float, where=("--start", "--goal")) -> PlannedTube:
    """Plan a tube from ``start`` to ``goal`` [m] for agents of radii ``r_s``, ``r_a``
    (steps 1 to 4); ``where`` names the start and goal in errors.

    Raises:
        PlanError: start or goal off the map, blocked or too close to an obstacle; no path;
            a passage narrower than ``2 r_a`` (where, and how wide).
    """
    if not (0 < safety_radius < avoidance_radius):
        raise PlanError(f"safety radius {safety_radius:g} m and avoidance radius "
                        f"{avoidance_radius:g} m: need 0 < r_s < r_a")
    need = avoidance_radius
    clearance = clearance_map(occ)
    s_cell = _check_point(occ, clearance, where[0], start, need)
    g_cell = _check_point(occ, clearance, where[1], goal, need)
    if s_cell == g_cell:
        raise PlanError(f"{where[0]} ({start[0]:g}, {start[1]:g}) and {where[1]} "
                        f"({goal[0]:g}, {goal[1]:g}) are the same place: a tube needs a way "
                        f"from one to the other")
    ok = clearance >= need
    cells = shortest_path(ok, clearance, need, s_cell, g_cell)
    if cells is None:
        width = bottleneck(clearance, s_cell, g_cell)
        if width == 0.0:
            raise PlanError(f"no path from the start ({start[0]:g}, {start[1]:g}) to the "
                            f"goal ({goal[0]:g}, {goal[1]:g}) through free space")
        spot = _narrowest(occ, clearance, width, s_cell, g_cell)
        raise PlanError(f"the narrowest passage on the way, at ({spot[0]:.2f}, "
                        f"{spot[1]:.2f}), is {2 * width:.2f} m wide (clear of obstacles); "
                        f"the tube needs 2 r_a = {2 * need:g} m")
    path = _cells_to_world(occ, cells)
    path[0], path[-1] = start, goal
    return tube_along(occ, clearance, path, safety_radius, need)


def tube_along(occ: OccupancyMap, clearance: np.ndarray, path: np.ndarray,
               safety_radius: float, avoidance_radius: float) -> PlannedTube:
    """The tube along a grid path ``(K, 2)`` [m] (steps 3 and 4), its ends the path's.

    Raises:
        PlanError: a quadrangle that cannot be made convex and free; a tube that fails the
            project's checks.
    """
    need = avoidance_radius
    keep = simplify(occ, clearance, path, need)
    for _ in range(MAX_REFINE):
        points = path[keep]
        headings, widths = build_tube(occ, clearance, points, need)
        left, right = _corners(points, headings, widths)
        try:
            short = [c.quadrangle for c in Tube(left, right).clearance(safety_radius)
                     if c.margin <= 0]
        except TubeError as exc:
            raise PlanError(f"the planned tube fails the project's checks: {exc}") from None
        if not short:
            break
        keep = _refine(keep, short)
    return PlannedTube(path, points, headings, widths, left, right)


def plan(occ: OccupancyMap, start, goal, n_agents: int, safety_radius: float,
         avoidance_radius: float, max_speed: float, frame_id: str = "map",
         reach: float = REACH) -> Plan:
    """Plan a tube from ``start`` to ``goal`` [m], its end and exit area around the goal
    (the tube ending up to ``reach`` [m] before it), and place ``n_agents`` agents in it.

    Raises:
        PlanError: as :func:`plan_tube` and :func:`plan_end`; too many agents for the first
            quadrangle; a tube that fails the project's checks.
    """
    t0 = time.perf_counter()
    if n_agents < 1 or not max_speed > 0:
        raise PlanError(f"--agents must be >= 1 and --max-speed > 0, got {n_agents} and "
                        f"{max_speed:g}")
    tube = plan_tube(occ, start, goal, safety_radius, avoidance_radius)
    ending = plan_end(occ, tube, goal, n_agents, safety_radius, avoidance_radius, reach,
                      frame_id)
    points, headings, widths = tube.waypoints, tube.headings, tube.half_widths
    length0 = float(np.linalg.norm(points[1] - points[0]))
    if len(points) == 2:  # one quadrangle: the agents stand in what is left of it
        length0 -= ending.cut
        widths = np.array([widths[0], 0.5 * float(ending.tube.section_widths[-1])])
    turn = abs(math.remainder(headings[1] - headings[0], 2 * math.pi))
    positions = place_agents(points[0], headings[0], (widths[0], widths[1] * math.cos(turn)),
                             length0, n_agents, safety_radius, avoidance_radius)
    left, right = ending.tube.left, ending.tube.right
    scenario = {
        "tube": {"frame_id": frame_id, "left": _rounded(left), "right": _rounded(right)},
        "agents": {"safety_radius": float(safety_radius),
                   "avoidance_radius": float(avoidance_radius),
                   "max_speed": float(max_speed), "positions": _rounded(positions)},
        "exit": {"polygon": _rounded(ending.polygon)},
        # Long enough to pass, park and come to rest.
        "sim": {"duration": float(math.ceil(3.0 * tube.length / max_speed + 60.0))},
    }
    _validate(scenario)
    return Plan(scenario, tube.path, points, widths, tube.length, time.perf_counter() - t0)


def plan_end(occ: OccupancyMap, planned: PlannedTube, goal, n_agents: int,
             safety_radius: float, avoidance_radius: float, reach: float = REACH,
             frame_id: str = "map") -> Ending:
    """The end of a tube planned to ``goal`` and its exit area around the goal
    (:func:`vtube_planning.exit_plan.exit_around`, on the tube's vertices as a scenario
    writes them).

    Raises:
        PlanError: no area holds ``n_agents`` slots there; it names the nearest goal on the
            way that has room, if one has (tried every ``reach`` back along the path).
    """
    tube = Tube(np.array(_rounded(planned.left)), np.array(_rounded(planned.right)), frame_id)
    ending = exit_around(occ, tube, goal, n_agents, safety_radius, avoidance_radius, reach)
    if ending is not None:
        return ending
    x, y = goal
    what = (f"no room for {n_agents} agents around the goal ({x:g}, {y:g}) (the tube may end "
            f"up to {reach:g} m before it)")
    nearer = _nearest_goal_with_room(occ, planned, n_agents, safety_radius,
                                     avoidance_radius, reach)
    if nearer is None:
        raise PlanError(f"{what}, nor at any goal on the way: fly fewer agents")
    raise PlanError(f"{what}; the nearest goal with room on the way: ({nearer[0]:.1f}, "
                    f"{nearer[1]:.1f})")


def _nearest_goal_with_room(occ, planned: PlannedTube, n_agents, safety_radius,
                            avoidance_radius, reach):
    """The first point of the grid path, every ``reach`` [m] back from its end, to which
    a tube and an exit area for ``n_agents`` are planned (its own tube: the path up to
    it); None if there is none."""
    clearance = clearance_map(occ)
    path = planned.path
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    for back in np.arange(reach, along[-1], reach):
        k = int(np.searchsorted(along, along[-1] - back, side="right"))
        if k < 2 or along[k - 1] < 2 * avoidance_radius:
            break
        sub = path[:k]
        try:
            shorter = tube_along(occ, clearance, sub, safety_radius, avoidance_radius)
            tube = Tube(np.array(_rounded(shorter.left)), np.array(_rounded(shorter.right)))
            if exit_around(occ, tube, sub[-1], n_agents, safety_radius, avoidance_radius,
                           reach) is not None:
                return sub[-1]
        except (PlanError, TubeError):
            continue
    return None


def _refine(keep: list[int], quadrangles: list[int]) -> list[int]:
    """Waypoint indices with the path's midpoint added to each segment around the given
    quadrangles (1-based): a finer chord of the path turns less at each section, which
    lowers the revised safety radius Theorem 2 (iii) asks for."""
    segments = {k for q in quadrangles for k in (q - 2, q - 1, q) if 0 <= k < len(keep) - 1}
    out = []
    for k, index in enumerate(keep[:-1]):
        out.append(index)
        if k in segments and keep[k + 1] - index > 1:
            out.append((index + keep[k + 1]) // 2)
    return [*out, keep[-1]]


def _narrowest(occ, clearance, width, s_cell, g_cell):
    ok = clearance >= width
    cells = shortest_path(ok, clearance, max(width, 1e-9), s_cell, g_cell)
    along = clearance[cells[:, 0], cells[:, 1]]
    return _cells_to_world(occ, cells[[int(np.argmin(along))]])[0]


def _rounded(points) -> list:
    return [[round(float(x), 6) for x in p] for p in points]


def _validate(scenario: dict) -> Scenario:
    try:
        checked = scenario_from_dict(scenario, "<planned>")
        checked.tube.check_clearance(checked.safety_radius, checked.avoidance_radius)
    except (ScenarioError, TubeError) as exc:
        raise PlanError(f"the planned tube fails the project's checks: {exc}") from None
    return checked
