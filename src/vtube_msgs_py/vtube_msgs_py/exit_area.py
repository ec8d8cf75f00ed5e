"""The exit area past the finishing line, its parking slots, and the airspace of a whole
flight (pure numpy, no ROS).

Room: layer 1, pure geometry, beside :mod:`vtube_msgs_py.tube`. The paper's Assumption 2
says an arrived agent "quits the tube"; vtube makes that real: past the finishing line
every agent flies into the **exit area**, a convex polygon one of whose edges holds the
finishing line (the edge may run on past either end of it), to a **parking slot**, and
stops there. The slots are filled farthest from the finishing line first (see
:attr:`ExitArea.slots`; in front of the line that is deepest first): a later arrival's
slot is never farther from the line than a parked agent's, so no parked agent stands
between the finishing line and a slot still to be filled.

The **airspace** of a flight is the tube with its exit area; its boundary is every leg,
the start section (the entry is a wall: Theorem 2 keeps agents off the whole boundary of
the tube) and the exit area's boundary but the finishing line (what its edge holds beyond
the line's ends is wall).

Positions are arrays ``(M, 2)`` in metres, in the tube's frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from vtube_msgs_py.tube import (
    Tube,
    TubeError,
    _convex_separated,
    _fmt,
    rot90_ccw,
    rot90_cw,
    segment_distance,
)

#: Vertices closer than this are the same point [m].
VERTEX_TOLERANCE = 1e-6
#: An agent within this fraction of ``r_s`` of its slot and slower than REST_SPEED is
#: parked (the agents decide it, and the analysis judges it, by these).
PARK_TOLERANCE = 0.25
#: Slower than this is at rest [m/s].
REST_SPEED = 0.05
#: The arrival behaviours (``on_arrival``).
PARK, LAND, FLY_ON, AUTO = "park", "land", "fly_on", "auto"
#: Slack of the slot checks [m]: an area sent as ``PolygonStamped`` has float32 vertices
#: (7.6e-6 m apart at 100 m from the origin).
SLOT_TOLERANCE = 1e-4


@dataclass(frozen=True)
class ExitArea:
    """A validated exit area of a tube.

    Attributes:
        polygon: Vertices, counter-clockwise, the finishing line's left vertex then its
            right vertex first (edge 0 is the finishing line), ``(K, 2)`` [m]. Where the
            given polygon's edge runs on past an end of the line, that edge's far vertex
            follows (or precedes) it on the same straight line: those pieces are walls.
        slots: Parking slots in the order they are filled (:func:`fill_order`):
            farthest from the finishing line first (in front of it, the depth along
            ``t_c,N``), then from left to right, ``(S, 2)`` [m].
        finish: ``(2, 2)`` the finishing line ``[p_fl,N, p_fr,N]`` [m].
    """

    polygon: np.ndarray
    slots: np.ndarray
    finish: np.ndarray = field(repr=False)

    @cached_property
    def t(self) -> np.ndarray:
        """``t_c,N``: the forward unit normal of the finishing line."""
        return _frozen(rot90_ccw(_unit(self.finish[1] - self.finish[0])))

    def depth(self, points) -> np.ndarray:
        """How far past the finishing line each point ``(M, 2)`` is, along ``t_c,N`` [m]."""
        return (np.atleast_2d(points) - self.finish[0]) @ self.t

    @cached_property
    def halfplanes(self) -> np.ndarray:
        """``(K, 3)``: inward unit normal and offset of each edge, ``n . p - c >= 0``
        inside; edge 0 is the finishing line."""
        a, b = self.polygon, np.roll(self.polygon, -1, axis=0)
        n = rot90_ccw((b - a) / np.linalg.norm(b - a, axis=1, keepdims=True))
        return _frozen(np.column_stack([n, (n * a).sum(axis=1)]))

    @cached_property
    def walls(self) -> np.ndarray:
        """Every edge but the finishing line, ``(K-1, 2, 2)`` [m]."""
        a, b = self.polygon, np.roll(self.polygon, -1, axis=0)
        return _frozen(np.stack([a, b], axis=1)[1:])

    def inside_distance(self, points) -> np.ndarray:
        """Smallest distance of each point ``(M, 2)`` to an edge's line, the finishing line
        included: positive inside the polygon [m]."""
        h = self.halfplanes
        return (np.atleast_2d(points) @ h[:, :2].T - h[:, 2]).min(axis=1)

    def contains(self, points, tol: float = 1e-9) -> np.ndarray:
        """Whether each point ``(M, 2)`` is in the closed polygon."""
        return self.inside_distance(points) >= -tol


def _frozen(array: np.ndarray) -> np.ndarray:
    """``array``, read-only: derived arrays are computed once and shared (an agent asks for
    them at every step)."""
    array.setflags(write=False)
    return array


def resolve_on_arrival(on_arrival: str, has_exit: bool) -> str:
    """``auto`` is ``park`` where there is an exit area, else ``fly_on``.

    Raises:
        ValueError: ``park`` or ``land`` without an exit area.
    """
    if on_arrival == AUTO:
        return PARK if has_exit else FLY_ON
    if on_arrival in (PARK, LAND) and not has_exit:
        raise ValueError(f"agents.on_arrival: {on_arrival!r} needs an exit area, and there is "
                         f"none (add an exit section, or use fly_on)")
    return on_arrival


def grid_slots(polygon: np.ndarray, finish: np.ndarray, spacing: float,
               inset: float) -> np.ndarray:
    """The default slots: rows parallel to the finishing line, ``spacing`` apart, from
    ``inset`` past it; in each row as many slots ``spacing`` apart as fit ``inset`` inside
    every edge, centred in the room the row has. In fill order, ``(S, 2)`` [m].
    """
    t = rot90_ccw(_unit(finish[1] - finish[0]))
    u = rot90_cw(t)
    origin = finish[0]
    a, b = polygon, np.roll(polygon, -1, axis=0)
    n = rot90_ccw((b - a) / np.linalg.norm(b - a, axis=1, keepdims=True))
    c = (n * a).sum(axis=1) + inset
    deepest = float(((polygon - origin) @ t).max())
    slots = []
    depth = inset
    while depth <= deepest - inset + VERTEX_TOLERANCE:
        # On the row p = origin + depth t + s u: n.p >= c  <=>  (n.u) s >= c - n.(origin + depth t)
        base = origin + depth * t
        nu, rhs = n @ u, c - n @ base
        lo, hi = -np.inf, np.inf
        feasible = True
        for k in range(len(n)):
            if abs(nu[k]) < VERTEX_TOLERANCE:  # an edge along the row (to rounding)
                feasible &= rhs[k] <= VERTEX_TOLERANCE
            elif nu[k] > 0:
                lo = max(lo, rhs[k] / nu[k])
            else:
                hi = min(hi, rhs[k] / nu[k])
        if feasible and hi >= lo - VERTEX_TOLERANCE:
            count = int(np.floor((hi - lo) / spacing + VERTEX_TOLERANCE)) + 1
            mid = 0.5 * (lo + hi)
            for k in range(count):
                slots.append(base + (mid + (k - 0.5 * (count - 1)) * spacing) * u)
        depth += spacing
    return fill_order(np.array(slots).reshape(-1, 2), finish)


def fill_order(slots: np.ndarray, finish: np.ndarray) -> np.ndarray:
    """Slots ``(S, 2)`` sorted farthest from the finishing line first, then left to right
    (as seen travelling). In front of the line the distance is the depth (deepest first,
    to the bit); beside it, beyond one of its ends, the distance from that end: the slots
    out there are filled before those in front of the line, which agents coming through
    the line would otherwise pass on their way out (8 agents in a planned area that ran
    on 2.4 m past the line's end: 2 of them stopped against each other in the harshest
    campaign loop)."""
    t = rot90_ccw(_unit(finish[1] - finish[0]))
    u = rot90_cw(t)
    depth = (slots - finish[0]) @ t
    lateral = (slots - finish[0]) @ u
    far = distance_from_line(depth, lateral, float((finish[1] - finish[0]) @ u))
    return slots[np.lexsort((lateral, -np.round(far, 9)))]


def distance_from_line(depth, lateral, width: float) -> np.ndarray:
    """How far points are from a finishing line ``width`` [m] long, the key of
    :func:`fill_order`: each point's ``depth`` past it and ``lateral`` offset from its left
    end towards its right [m] (any shape); in front of the line, the depth itself."""
    beyond = np.maximum(np.maximum(-lateral, lateral - width), 0.0)
    return np.where(beyond > 0.0, np.hypot(depth, beyond), depth)


def make_exit_area(tube: Tube, polygon, slots=None, *, safety_radius: float | None = None,
                   avoidance_radius: float | None = None,
                   n_agents: int | None = None) -> ExitArea:
    """Validate an exit area for a tube and the agents' radii.

    Args:
        tube: The tube whose finishing line the area adjoins.
        polygon: ``(K, 2)`` convex polygon, either orientation; the finishing line lies
            within one of its edges (its ends may be vertices, or lie inside the edge) [m].
        slots: Optional explicit slots ``(S, 2)`` [m]; default :func:`grid_slots` at
            ``2 r_a``, ``r_a`` inside every edge.
        safety_radius: ``r_s`` [m].
        avoidance_radius: ``r_a`` [m]. Slots are ``r_a`` inside every edge and ``2 r_a``
            apart, so that a parked agent feels no barrier of a wall or of another parked
            agent (its disc is then more than ``r_s`` inside the area). Without radii
            (an area read back from a bag) the slots must be given and are not checked.
        n_agents: If given, the area must hold a slot for each.

    Raises:
        TubeError: one line naming what is wrong and the values.
    """
    poly = _as_points("polygon", polygon, 3, "vertices")
    finish = np.array([tube.left[-1], tube.right[-1]])
    poly, corners = _starting_at_finish(poly, finish)
    turns = _turns(corners)
    if not np.all(turns > 0):
        raise TubeError(f"exit.polygon: not strictly convex (turn cross products "
                        f"{_fmt(turns)} for vertices {_fmt(corners)})")
    ahead = (corners[2:] - finish[0]) @ tube.forward_normals[-1]
    if ahead.min() <= VERTEX_TOLERANCE:
        k = int(np.argmin(ahead)) + 2
        raise TubeError(f"exit.polygon: vertex {_fmt(corners[k])} is not past the finishing "
                        f"line (depth {ahead.min():.6g} m); the exit area must lie beyond it")
    for q in range(1, tube.n_quads):
        if not _convex_separated(poly, tube.quadrangle(q)):
            raise TubeError(f"exit.polygon: overlaps quadrangle {q} of the tube")
    if slots is None:
        if avoidance_radius is None:
            raise TubeError("exit: without the agents' radii the slots must be given")
        chosen = grid_slots(poly, finish, 2.0 * avoidance_radius, avoidance_radius)
    else:
        chosen = fill_order(_as_points("slots", slots, 1, "slots"), finish)
    area = ExitArea(poly, chosen, finish)
    for p in area.polygon, area.slots, area.finish:
        p.setflags(write=False)
    if slots is not None and avoidance_radius is not None:
        _check_slots(area, 2.0 * avoidance_radius, avoidance_radius)
    spacing = None if avoidance_radius is None else 2.0 * avoidance_radius
    if n_agents is not None and len(chosen) < n_agents:
        how = "given" if slots is not None else \
            f"fit (a grid {spacing:g} m apart, r_a = {avoidance_radius:g} m inside the edges)"
        raise TubeError(f"exit: {len(chosen)} slots {how} for {n_agents} agents; every agent "
                        f"needs one")
    return area


def _check_slots(area: ExitArea, spacing: float, inset: float) -> None:
    inside = area.inside_distance(area.slots)
    for i in np.flatnonzero(inside < inset - SLOT_TOLERANCE):
        raise TubeError(f"exit.slots: slot {_fmt(area.slots[i])} is {inside[i]:.6g} m inside "
                        f"the exit area; needs r_a = {inset:g} m")
    if len(area.slots) > 1:
        d = np.linalg.norm(area.slots[:, None] - area.slots[None], axis=2)
        np.fill_diagonal(d, np.inf)
        i, j = np.unravel_index(np.argmin(d), d.shape)
        if d[i, j] < spacing - SLOT_TOLERANCE:
            raise TubeError(f"exit.slots: slots {_fmt(area.slots[i])} and "
                            f"{_fmt(area.slots[j])} are {d[i, j]:.6g} m apart; need "
                            f"2 r_a = {spacing:g} m")


def boundary_segments(tube: Tube, exit_area: ExitArea | None = None,
                      oriented: bool = False) -> np.ndarray:
    """The airspace's walls, ``(K, 2, 2)`` [m]: the legs (``Tube.leg_segments``: left legs
    1..N, then right legs 1..N), the start section, then the exit area's edges but the
    finishing line. With ``oriented`` every segment runs with the airspace on its left (its
    inward normal is ``rot90_ccw(b - a)``): the left legs backwards."""
    legs = np.array(tube.leg_segments)
    if oriented:
        n = tube.n_quads
        legs[:n] = legs[:n, ::-1]
    parts = [legs, np.array([[tube.left[0], tube.right[0]]])]
    if exit_area is not None:
        parts.append(exit_area.walls)
    return np.ascontiguousarray(np.concatenate(parts))


def in_airspace(tube: Tube, exit_area: ExitArea | None, points) -> np.ndarray:
    """Whether each point ``(M, 2)`` is in the tube or its exit area."""
    inside = tube.contains(points)
    if exit_area is not None:
        inside |= exit_area.contains(points)
    return inside


def airspace_distance(tube: Tube, exit_area: ExitArea | None, points) -> np.ndarray:
    """Signed distance of each point ``(M, 2)`` to the airspace's walls (legs, start
    section, exit edges), positive inside, ``(M,)`` [m]. Without an exit area a point past
    the finishing line is in open space: NaN (nothing known to judge it against)."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    d = segment_distance(pts, boundary_segments(tube, exit_area))
    out = np.where(in_airspace(tube, exit_area, pts), d, -d)
    if exit_area is None:
        out[tube.locate(pts) > tube.n_quads] = np.nan
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _turns(poly: np.ndarray) -> np.ndarray:
    e = np.roll(poly, -1, 0) - poly
    f = np.roll(e, -1, 0)
    return e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]


def _as_points(key: str, value, least: int, what: str) -> np.ndarray:
    """``(K, 2)`` finite floats, ``K >= least``; a ``TubeError`` naming ``exit.<key>``."""
    try:
        points = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TubeError(f"exit.{key}: not a list of [x, y] pairs: {value!r}"[:200]) from None
    if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < least:
        raise TubeError(f"exit.{key}: expected at least {least} [x, y] {what}, got shape "
                        f"{points.shape}")
    if not np.isfinite(points).all():
        raise TubeError(f"exit.{key}: non-finite value in {points.tolist()}")
    return points


def _starting_at_finish(poly: np.ndarray,
                        finish: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The area's vertices counter-clockwise from ``p_fl,N`` then ``p_fr,N`` (see
    :attr:`ExitArea.polygon`), and its corners: the polygon as given, counter-clockwise
    from the start ``a`` of the edge ``a b`` that holds the finishing line.

    The line lies within ``a b``: both its ends within ``SLOT_TOLERANCE`` of the edge,
    ``p_fl,N`` on ``a``'s side (so the area lies past the line). A vertex at an end of the
    line inside a straight edge (an area received as its own polygon) is no corner. The
    error names what is wrong."""
    if np.sum(_turns(poly)) < 0:
        poly = poly[::-1]
    poly = _without_inner_ends(poly, finish)
    a, b = poly, np.roll(poly, -1, axis=0)
    edges = np.stack([a, b], axis=1)
    lying = np.array([[segment_distance(f[None], edges[k:k + 1])[0] <= SLOT_TOLERANCE
                       for k in range(len(poly))] for f in finish])
    for k in range(2):
        if not lying[k].any():
            raise TubeError(f"exit.polygon: does not hold the finishing line: its "
                            f"{('left', 'right')[k]} end {_fmt(finish[k])} lies on none of "
                            f"its edges")
    forward = (b - a) @ (finish[1] - finish[0]) > 0
    both = np.flatnonzero(lying[0] & lying[1] & forward)
    if not both.size:
        raise TubeError(f"exit.polygon: the finishing line {_fmt(finish)} does not lie "
                        f"within one of its edges (or the polygon lies on the tube's side "
                        f"of it)")
    corners = np.roll(poly, -int(both[0]), axis=0)
    head = [finish[0], finish[1]]
    if np.linalg.norm(corners[1] - finish[1]) > VERTEX_TOLERANCE:
        head.append(corners[1])
    tail = [corners[0]] if np.linalg.norm(corners[0] - finish[0]) > VERTEX_TOLERANCE else []
    return np.array(head + list(corners[2:]) + tail), corners


def _without_inner_ends(poly: np.ndarray, finish: np.ndarray) -> np.ndarray:
    """``poly`` without the vertices at an end of the finishing line that lie within
    ``SLOT_TOLERANCE`` of the straight edge their two neighbours make, strictly between
    them."""
    keep = []
    for k, p in enumerate(poly):
        prev, nxt = poly[k - 1], poly[(k + 1) % len(poly)]
        at_end = np.linalg.norm(finish - p, axis=1).min() <= VERTEX_TOLERANCE
        inner = (at_end and len(poly) > 3
                 and min(np.linalg.norm(p - prev), np.linalg.norm(nxt - p)) > VERTEX_TOLERANCE
                 and (p - prev) @ (nxt - p) > 0
                 and segment_distance(p[None], np.array([[prev, nxt]]))[0] <= SLOT_TOLERANCE)
        if not inner:
            keep.append(k)
    return poly[keep]


def as_received(tube: Tube, exit_area: ExitArea | None, safety_radius: float,
                avoidance_radius: float) -> tuple[Tube, ExitArea | None]:
    """The tube and its exit area as an agent receives them on ``/vtube/tube`` and
    ``/vtube/exit``: their vertices in single precision (``geometry_msgs/Point32``), the
    slots in double (``Pose``). The batch simulator's agents fly these, as live agents do.

    Raises:
        TubeError: rounded, they are no longer valid (a vertex a few nanometres off).
    """
    def wire(points) -> np.ndarray:
        return np.asarray(points, dtype=np.float32).astype(float)

    received = Tube.from_outline(wire(tube.outline()), tube.frame_id)
    if exit_area is None:
        return received, None
    return received, make_exit_area(received, wire(exit_area.polygon), exit_area.slots,
                                    safety_radius=safety_radius,
                                    avoidance_radius=avoidance_radius)
