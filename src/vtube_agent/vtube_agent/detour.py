"""Held up: an agent that stops making progress finds its way round what stops it (pure
maths, no ROS).

Room: layer 1, beside the laws. The paper's barriers stall in local minima: behind a row of
stopped agents (dead, landed, hovering) the line term pulls an agent forward and the
avoidance barrier pushes it back, an exact equilibrium it never leaves, though the tube may
leave room beside the row; in a pocket between stopped agents and a leg, forward leads
nowhere. The laws stay as they are; each agent's host (``AgentGroup.step``) watches its progress
along the tube and what is ahead of it (:class:`HeldUp`) and, once it has made less than
``r_s`` of progress in ``window`` seconds behind a neighbour that does not move, adds a
**detour** (:func:`detour`) to its law's sum, before the saturation:

* **A way round.** On a grid of ``r_s / 4`` cells over the square of its tracking range
  around it, a cell is free where it is inside the tube ``r_s`` (plus ``PASS_MARGIN r_s``)
  from the legs and ``2 r_s`` (plus the margin) from every neighbour it tracks. The
  shortest way (Dijkstra over the 8-connected free cells) from its own cell to the free
  cell reachable farthest along the tube (:meth:`~vtube_msgs_py.tube.Tube.progress`) is
  its detour; first with a comfortable margin, then a tight one. It must lead out, three
  quarters of the square's half-width farther along (or to the finishing line): a way to
  another place among the neighbours is none. No way: no passage, no detour, and it says
  so.
* **Following it.** It steers towards the point of that way ``r_a`` ahead of it (back and
  round where the way leads back), at ``DETOUR_GAIN v_m``: more than the line term's
  ``v_m``, which still pulls it forward.
* **Round the neighbours ahead.** Each neighbour ahead within the avoidance range adds its
  barrier's push turned a quarter, to the side the way goes: it changes no distance to
  that neighbour and carries the agent round it, where the push alone holds it back.
* The way is planned again every ``REPLAN`` seconds (neighbours move).

Safety stays the barriers' (near contact they exceed any bounded term, and the sum is
saturated after) and, under held commands, the guard's: the detour only changes where the
agent asks to go.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from vtube_msgs_py.tube import Tube, rot90_cw

#: The margin a free cell keeps beyond ``2 r_s`` from a neighbour and ``r_s`` from a leg, over
#: ``r_s``.
PASS_MARGIN = 0.1
#: The quarter-turned push of a neighbour ahead, over the push.
TURN = 1.0
#: The detour's speed towards its way, over ``v_m``.
DETOUR_GAIN = 2.0
#: The way's grid cells, over ``r_s``: fine enough for a lane ``2.1 r_s`` from a stopped
#: agent and ``1.1 r_s`` from a leg at a slant (at ``r_s / 2`` such lanes closed where the
#: way had to cut a corner).
CELL = 0.25
#: A way must lead this share of the grid's half-width farther along the tube.
REACH = 0.75
#: A held-up agent plans its way again this often [s].
REPLAN = 0.5
#: The most ways one host plans in one step (``AgentGroup`` steps a host's agents together):
#: a crowd held up at once, the back rows of 300 agents waiting their turn, plans over
#: several steps instead of stalling its host (75 agents a process took more than 3 s for
#: one step, and the sim declared them dead). An agent whose turn has not come keeps the
#: way it had, and without one says it is planning. A count, not a time: the same in the
#: batch and live.
PLANS_PER_STEP = 4
#: An agent that has not moved since its flight began is judged after this many windows.
START_PATIENCE = 3.0


class HeldUp:
    """Whether an agent is held up **behind the stopped**, judged over the last ``window``
    [s] of its flight (its steps in the tube before arrival): it made less than
    ``distance`` [m] of progress along the tube, and at half the steps of the window or
    more a neighbour ahead of it within ``2 (r_a + r_s)`` moved slower than ``distance /
    window`` (dead, landed, hovering, held by its failsafe: :func:`stopped_ahead`). Its own
    progress alone never decides: in a flow that moves (faster than ``distance`` a window),
    however densely, every agent ahead moves. The share of steps (not every step) keeps a
    stopped neighbour stopped through the noise of its tracked speed; a way ahead that
    moves again hands the detour back within a window. Until it has first moved
    ``distance`` from where its flight began, an agent waits ``START_PATIENCE`` windows: at
    a packed start the back rows stand behind rows that have not moved yet, a queue about
    to flow, not a row that never will."""

    def __init__(self, window: float, distance: float):
        self.window, self.distance = float(window), float(distance)
        #: ``(time [s], progress [m], a stopped neighbour ahead)`` over the window.
        self.samples: deque[tuple[float, float, bool]] = deque()
        self._stopped = 0
        #: Where and when its flight began ``(time [s], progress [m])``, and whether it has
        #: moved ``distance`` since.
        self.began: tuple[float, float] | None = None
        self.moved = False
        #: Since when it is held up [s], or None.
        self.since: float | None = None
        #: Its way round (:func:`way_round`) and when it was planned [s].
        self.way: np.ndarray | None = None
        self.planned = -math.inf

    @property
    def stopped_speed(self) -> float:
        """Below this speed a neighbour is stopped [m/s]: the pace that holds the agent up."""
        return self.distance / self.window

    def clear(self) -> None:
        """Not flying the tube (hovering, parking, arrived): no judgement."""
        self.samples.clear()
        self._stopped = 0
        self.began, self.moved = None, False
        self.since = None
        self.planned = -math.inf

    def observe(self, now: float, progress: float, stopped: bool = True) -> float | None:
        """The agent is at ``progress`` [m] at ``now`` [s], with (``stopped``) or without
        a stopped neighbour ahead; returns :attr:`since`."""
        samples = self.samples
        samples.append((now, progress, stopped))
        self._stopped += stopped
        while len(samples) > 1 and samples[1][0] <= now - self.window:
            self._stopped -= samples.popleft()[2]
        if self.began is None:
            self.began = (now, progress)
        self.moved = self.moved or progress - self.began[1] >= self.distance
        first_t, first_s, _ = samples[0]
        patient = not self.moved and now - self.began[0] < START_PATIENCE * self.window
        if not patient and now - first_t >= self.window and \
                progress - first_s < self.distance and 2 * self._stopped >= len(samples):
            if self.since is None:
                self.since = now
        else:
            self.since = None  # not flown long enough to tell, moving, or nothing stopped
        if self.since is None:
            self.planned = -math.inf
        return self.since

    def plan_due(self, now: float) -> bool:
        """Whether its way is to be planned (again) now (the planner then sets
        :attr:`planned`)."""
        return now - self.planned >= REPLAN


def stopped_ahead(lead: np.ndarray, velocities: np.ndarray, pair_i: np.ndarray,
                  pair_j: np.ndarray, forward: np.ndarray, reach: np.ndarray,
                  stopped_speed: np.ndarray) -> np.ndarray:
    """Which of ``rows = len(forward)`` agents has a stopped neighbour ahead, ``(rows,)``
    bool: a pair ``(pair_i, pair_j)`` of rows of ``lead`` ``(R, 2)`` [m] with tracked
    ``velocities`` ``(R, 2)`` [m/s] whose neighbour ``j`` is ahead of agent ``i`` along its
    quadrangle's ``forward[i]`` normal, within ``reach[i]`` [m] (``2 (r_a + r_s)``), and
    slower than ``stopped_speed[i]`` [m/s]. Every agent of a host in one pass over the
    pairs."""
    rows = len(forward)
    d = lead[pair_j] - lead[pair_i]
    ahead = (np.einsum("ij,ij->i", d, forward[pair_i]) > 0.0) & \
        (np.hypot(d[:, 0], d[:, 1]) <= reach[pair_i])
    slow = np.hypot(velocities[pair_j, 0], velocities[pair_j, 1]) < stopped_speed[pair_i]
    return np.bincount(pair_i[ahead & slow], minlength=rows) > 0


def _grid_graph(free: np.ndarray, cell: float) -> csr_matrix:
    """The 8-connected graph of the ``free`` cells of a grid (no corner cutting), edges
    weighted by their length [m]."""
    h, w = free.shape
    index = np.arange(h * w).reshape(h, w)
    rows, cols, lengths = [], [], []
    for dr, dk in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = free[max(0, -dr):h - max(0, dr), max(0, -dk):w - max(0, dk)]
        r0, r1 = max(0, dr), h - max(0, -dr)
        k0, k1 = max(0, dk), w - max(0, -dk)
        ok = a & free[r0:r1, k0:k1]
        if dr and dk:  # both cells beside the diagonal free too
            ok &= free[max(0, -dr):h - max(0, dr), k0:k1] & free[r0:r1, max(0, -dk):w - max(0, dk)]
        src = index[max(0, -dr):h - max(0, dr), max(0, -dk):w - max(0, dk)][ok]
        dst = index[r0:r1, k0:k1][ok]
        rows += [src, dst]
        cols += [dst, src]
        lengths += [np.full(2 * len(src), cell * math.hypot(dr, dk))]
    return csr_matrix((np.concatenate(lengths), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(h * w, h * w))


def way_round(own: np.ndarray, others: np.ndarray, tube: Tube, safety_radius: float,
              avoidance_radius: float, span: float) -> np.ndarray | None:
    """The way from ``own`` to the free point farthest along the tube within ``span`` [m]
    of it (see the module text), ``(K, 2)`` [m] from ``own`` on; None if that is not out
    past what holds it: ``REACH span`` farther along (a way that leads only to another
    place among the neighbours is none), or to within ``r_s`` of the finishing line.
    Planned with a comfortable margin first (``(r_a - r_s) / 2`` more), then with the
    tight one; then over twice the span (a passage on the far side of a wide tube), the
    neighbours beyond ``span`` unknown."""
    for reach in (span, 2.0 * span):
        way = _way(own, others, tube, safety_radius, avoidance_radius, reach)
        if way is not None:
            return way
    return None


def _way(own, others, tube: Tube, safety_radius: float, avoidance_radius: float,
         span: float) -> np.ndarray | None:
    """:func:`way_round` over one square of half-width ``span`` [m]."""
    r_s = safety_radius
    cell = CELL * r_s
    k = int(math.ceil(span / cell))
    axis = np.arange(-k, k + 1) * cell
    xs, ys = np.meshgrid(own[0] + axis, own[1] + axis)
    centres = np.column_stack([xs.ravel(), ys.ravel()])
    progress = tube.progress(centres)
    here = float(tube.progress(own[None])[0])
    needed = min(REACH * span, float(tube.centreline_cumulative[-1]) - here - r_s)
    walls = tube.boundary_distance(centres)
    # Each cell's nearest neighbour, once for both margins.
    nearest = cKDTree(np.asarray(others, float).reshape(-1, 2)).query(centres)[0] \
        if len(others) else np.full(len(centres), np.inf)
    start = k * (2 * k + 1) + k  # own cell, the centre, free or not
    for margin in (PASS_MARGIN * r_s + 0.5 * (avoidance_radius - r_s), PASS_MARGIN * r_s):
        free = (walls >= r_s + margin) & (nearest > 2.0 * r_s + margin)
        free[start] = True
        graph = _grid_graph(free.reshape(2 * k + 1, 2 * k + 1), cell)
        length, parent = dijkstra(graph, indices=start, return_predecessors=True)
        reached = np.flatnonzero(np.isfinite(length))
        # The farthest along the tube, and of those the nearest.
        best = reached[np.lexsort((length[reached], -progress[reached]))[0]]
        if progress[best] >= here + needed:
            path = [best]
            while path[-1] != start:
                path.append(int(parent[path[-1]]))
            return np.vstack([own, centres[path[-2::-1]]])
    return None


def detour(own: np.ndarray, others: np.ndarray, tube: Tube, safety_radius: float,
           avoidance_radius: float, max_speed: float, pair_gain: Callable[[float], float],
           way: np.ndarray | None) -> tuple[np.ndarray, str]:
    """The detour velocity of a held-up agent at ``own`` ``(2,)`` along ``way``
    (:func:`way_round`, or None: no passage) among neighbours ``others`` ``(K, 2)`` [m]:
    ``(velocity (2,) [m/s], side)``, ``side`` ``left``, ``right``, ``ahead``, ``back`` or
    ``none`` (no way: zero). ``pair_gain(distance)`` is the law's avoidance gain ``b_ij``
    [1/s] (:meth:`~vtube_agent.laws.paper._PaperLaw.pair_gain`)."""
    if way is None:
        return np.zeros(2), "none"
    r_s, r_a = safety_radius, avoidance_radius
    # The point of the way r_a on from the point of it nearest the agent now.
    nearest = int(np.argmin(np.hypot(*(way - own).T)))
    steps = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(way[nearest:], axis=0).T))])
    carrot = way[nearest + int(np.searchsorted(steps, r_a).clip(0, len(steps) - 1))]
    heading = carrot - own
    length = float(np.hypot(*heading))
    if length < 1e-9:
        return np.zeros(2), "ahead"
    heading /= length
    velocity = DETOUR_GAIN * max_speed * heading
    q = min(max(int(tube.locate(own[None])[0]), 1), tube.n_quads)
    t = tube.forward_normals[q - 1]
    u = rot90_cw(t)  # to the right
    across, along = float(heading @ u), float(heading @ t)
    side = "back" if along < -0.5 else ("ahead" if abs(across) < 0.5 else
                                        ("right" if across > 0.0 else "left"))
    # Round the neighbours ahead: each one's push turned a quarter towards the way's side.
    others = np.asarray(others, float).reshape(-1, 2)
    reach = r_a + r_s
    for p in others:
        d = own - p
        r = float(np.hypot(*d))
        if r >= reach or float(-d @ t) <= 0.0:
            continue
        turned = np.array([d[1], -d[0]])
        if float(turned @ heading) < 0.0:
            turned = -turned
        velocity = velocity + TURN * pair_gain(r) * turned
    return velocity, side


__all__ = ["CELL", "DETOUR_GAIN", "PASS_MARGIN", "PLANS_PER_STEP", "REACH", "REPLAN",
           "START_PATIENCE", "TURN", "HeldUp", "detour", "stopped_ahead", "way_round"]
