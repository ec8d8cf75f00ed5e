"""After the finishing line: which parking slot is whose, and the parking law (pure maths,
no ROS).

Room: layer 1, beside ``vtube_agent.laws``. Assumption 2 of the paper made real: an agent
at the finishing line (from ``r_s`` before it, :meth:`Parking.parkers`) flies to a
slot of the exit area (``vtube_msgs_py.exit_area``) and stops there, and stays a neighbour
of everyone.

**Whose slot.** No IDs and no communication: every agent evaluates the same rule on the
same poses. With ``n`` agents parking, the slots in use are the first
``n`` in fill order (farthest from the finishing line first), and they are shared out by
the assignment of least total distance (``scipy.optimize.linear_sum_assignment``). That
assignment keeps a parked agent on its slot when another arrives (by the triangle
inequality, moving it can only cost more, unless its slot lies on the newcomer's straight
way, which farthest-first excludes), and it stays optimal while every agent flies straight
at its slot (each distance shrinks by as much as any distance can). Agents are sorted by
depth and lateral position first, so that every agent sees the same problem whatever its
own row.

**The parking law.** ``v = sat(k_p (s - p) + sum_j b_ij (p - p_j) + sum_w c_w, v_m)``: a
saturated spring towards the slot ``s`` (the negative gradient of a convex potential),
the paper's avoidance term towards **every** agent (in the tube, parking or parked), and
the paper's keeping barrier ``V_t`` on the distance to each wall of the airspace (the legs,
the start section and the exit area's edges, within ``r_a``), with ``r_s`` as its radius.
Near contact the barriers dwarf the spring, as in the paper's proof; at a slot (``r_a``
inside every wall, ``2 r_a`` from the next) the agent feels no barrier and comes to rest.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment

from vtube_agent.arrays import per_row
from vtube_agent.barrier import MIN_DISTANCE, avoidance_sums, barrier, saturate
from vtube_agent.neighbourhood import pairs_within
from vtube_msgs_py.exit_area import PARK_TOLERANCE, REST_SPEED, ExitArea, boundary_segments
from vtube_msgs_py.tube import Tube

#: Gain of the spring towards the slot [1/s]: within ``v_m / PARK_GAIN`` of its slot an
#: agent slows down, its distance shrinking as ``exp(-PARK_GAIN t)``.
PARK_GAIN = 2.0


def assign_slots(positions: np.ndarray, parking: np.ndarray, slots: np.ndarray,
                 t: np.ndarray, pin_radius: float = 0.0) -> np.ndarray:
    """The slot of each parking agent: index into ``slots`` (fill order), -1 for the others.

    Args:
        positions: ``(M, 2)`` [m].
        parking: ``(M,)`` bool, the agents that park (:meth:`Parking.parkers`, and the
            caller itself once it has arrived).
        slots: ``(S, 2)`` in fill order [m], ``S >= parking.sum()``.
        t: ``t_c,N`` (depth direction).
        pin_radius: An agent within this of a slot in use, and the only one, keeps it
            [m]; the others share the rest by least total distance. 0: all share all
            (see :func:`_pinned`).
    """
    out = np.full(len(positions), -1, np.int64)
    idx = np.flatnonzero(parking)
    if idx.size == 0:
        return out
    n = min(idx.size, len(slots))
    p = positions[idx]
    # Deepest first (then left to right): with more agents than slots the deepest keep
    # theirs, and the order is the same whatever the rows.
    order = np.lexsort((p @ np.array([t[1], -t[0]]), -np.round(p @ t, 9)))
    idx, p = idx[order][:n], p[order][:n]
    cost = _distances(p, slots[:n])
    if pin_radius > 0.0:
        pinned, own = _pinned(cost, pin_radius)
        out[idx[pinned]] = own[pinned]
        free_rows = np.flatnonzero(~pinned)
        free_cols = np.setdiff1d(np.arange(n), own[pinned], assume_unique=True)
        rows, cols = linear_sum_assignment(cost[np.ix_(free_rows, free_cols)])
        out[idx[free_rows[rows]]] = free_cols[cols]
        return out
    rows, cols = linear_sum_assignment(cost)
    out[idx[rows]] = cols
    return out


def _pinned(cost: np.ndarray, pin_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Which agents (rows of ``cost``, agents x slots in use [m]) sit on a slot, and the
    nearest slot of each: within ``pin_radius`` of it, and no other agent is.

    Why: the assignment of least total distance keeps a parked agent on its slot when
    another arrives (the module's docstring), so taking the parked ones out first gives
    the same slots, while the problem left is the agents still on their way. Every
    agent solved the whole ``n x n`` problem at every step, which for 40 to 100 agents
    past the line cost 0.05 to 0.65 ms per agent and step on these machines: a host of
    many agents, and the batch, spent most of the end of a flight there. Slots are
    ``2 r_a`` apart, so two agents within ``PARK_TOLERANCE r_s`` of one slot are in
    contact; should it happen, neither is pinned."""
    nearest = cost.argmin(axis=1)
    pinned = cost[np.arange(len(cost)), nearest] <= pin_radius
    taken = np.bincount(nearest[pinned], minlength=cost.shape[1])
    return pinned & (taken[nearest] == 1), nearest


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(len(a), len(b))`` distances between points ``(.., 2)`` [m]: what
    ``np.linalg.norm(a[:, None] - b[None], axis=2)`` gives, to the bit (the same squares,
    one sum, one root), without its general path (4 to 6 times slower for 40 to 100
    agents; every parking agent builds this matrix at every step)."""
    return np.sqrt(np.square(a[:, 0, None] - b[None, :, 0]) +
                   np.square(a[:, 1, None] - b[None, :, 1]))


def _lengths(v: np.ndarray) -> np.ndarray:
    """``(K,)`` lengths of vectors ``(K, 2)``: ``np.linalg.norm(v, axis=1)`` to the bit
    (see :func:`_distances`)."""
    return np.sqrt(np.square(v[:, 0]) + np.square(v[:, 1]))


@njit(cache=True)
def _park(pos, vm, targets, rows, pair_i, pair_j, walls, gains, spring):
    """Commands of the parking rows among 0..rows-1 (``targets[a]`` >= 0 row by row, a
    slot ``(2,)``: ``targets`` is ``(rows, 3)``: x, y, flag)."""
    r_s, r_a, k2, k3, eps_m, eps_s, eps_t = (gains[0], gains[1], gains[2], gains[3],
                                             gains[4], gains[5], gains[6])
    out = avoidance_sums(pos, pair_i, pair_j, rows, r_s, r_a, k2, eps_m, eps_s)
    for a in range(rows):
        if targets[a, 2] == 0.0:
            out[a, 0], out[a, 1] = 0.0, 0.0
            continue
        px, py, v_max = pos[a, 0], pos[a, 1], vm[a]
        gx, gy = saturate(spring * (targets[a, 0] - px), spring * (targets[a, 1] - py), v_max)
        out[a, 0] += gx
        out[a, 1] += gy
        for w in range(walls.shape[0]):
            ax, ay = walls[w, 0, 0], walls[w, 0, 1]
            ex, ey = walls[w, 1, 0] - ax, walls[w, 1, 1] - ay
            length2 = ex * ex + ey * ey
            lam = ((px - ax) * ex + (py - ay) * ey) / length2
            lam = min(max(lam, 0.0), 1.0)
            cx, cy = px - (ax + lam * ex), py - (ay + lam * ey)
            d = np.sqrt(cx * cx + cy * cy)
            if d >= r_a:
                continue
            side = -ey * (px - ax) + ex * (py - ay)  # > 0 on the airspace's side (left)
            if side < 0.0 and 0.0 < lam < 1.0:
                # Beyond the wall: push straight back in, as hard as the barrier can.
                norm = np.sqrt(length2)
                d, cx, cy = MIN_DISTANCE, -ey / norm, ex / norm
            else:
                d = max(d, MIN_DISTANCE)
                cx, cy = cx / d, cy / d
            _, dv = barrier(d, r_s, r_a, k3, eps_t, eps_s)
            out[a, 0] -= dv * cx
            out[a, 1] -= dv * cy
        out[a, 0], out[a, 1] = saturate(out[a, 0], out[a, 1], v_max)
    return out


class Parking:
    """Slots and the parking law for one tube, exit area and radii.

    Args:
        tube: The tube.
        exit_area: Its exit area.
        safety_radius: ``r_s`` [m].
        avoidance_radius: ``r_a`` [m].
        k2, k3, eps_m, eps_s, eps_t: The barriers' gains, as the paper's laws use them.
    """

    def __init__(self, tube: Tube, exit_area: ExitArea, safety_radius: float,
                 avoidance_radius: float, k2: float = 1.0, k3: float = 1.0,
                 eps_m: float = 1e-6, eps_s: float = 1e-6, eps_t: float = 1e-6):
        self.tube, self.exit_area = tube, exit_area
        self.safety_radius, self.avoidance_radius = float(safety_radius), float(avoidance_radius)
        self.walls = boundary_segments(tube, exit_area, oriented=True)
        self.gains = np.array([safety_radius, avoidance_radius, k2, k3, eps_m, eps_s, eps_t],
                              dtype=float)
        self.t = exit_area.t
        self.slots = np.ascontiguousarray(exit_area.slots)
        #: How far before the finishing line agents start to park, ``r_s`` [m]
        #: (:meth:`parkers`).
        self.approach = self.safety_radius

    @classmethod
    def for_law(cls, law, exit_area: ExitArea) -> Parking:
        """Parking with the barrier gains of ``law`` (the paper's defaults for other laws)."""
        s = law.settings
        gains = {k: getattr(s, k) for k in ("k2", "k3", "eps_m", "eps_s", "eps_t")
                 if hasattr(s, k)}
        return cls(law.tube, exit_area, law.safety_radius, law.avoidance_radius, **gains)

    def past_finish(self, positions) -> np.ndarray:
        """Whether each position ``(M, 2)`` is past the finishing line."""
        return self.exit_area.depth(positions) >= 0.0

    def parkers(self, positions) -> np.ndarray:
        """Whether each position ``(M, 2)`` parks: past the finishing line, or in the last
        quadrangle within ``r_s`` of the line (:attr:`approach`).

        Why the approach: the parking law is the only one that steers sideways towards a
        free slot. An agent that flew the tube's law up to the line met the agent parked
        (or parking) at the front slot in its lane head-on, the two held ``r_a + r_s``
        apart by the barrier, each pushing straight at the other: lab_park with four
        agents hosted in one process, at 50 Hz, stood still there for good, the last
        agent 3 cm before the line. Front-row slots are ``r_a`` past the line, so an agent
        one of them holds up head-on is within ``r_s`` of the line; from there on it counts
        in the assignment (every agent evaluates this on the same poses) and flies to its
        own slot, round the one in its way. (From ``r_a + r_s`` on, more slots were in use
        while the agents bound for them were still far, and in paper_sim_park with a
        0.3 s command latency three agents stopped short: see docs/whole-flight.md.)"""
        pos = np.atleast_2d(np.asarray(positions, dtype=float))
        depth = self.exit_area.depth(pos)
        near = depth >= -self.approach
        if not near.any():  # most steps of a flight: nobody near the line
            return near
        out = depth >= 0.0
        band = np.flatnonzero(near & ~out)
        if band.size:
            out[band] = self.tube.locate(pos[band]) == self.tube.n_quads
        return out

    def targets(self, positions, parking, pinned: bool = False) -> np.ndarray:
        """Slot index of each agent (-1: not parking), see :func:`assign_slots`: by least
        total distance over all (how a run is judged), or with the agents on a slot
        pinned to it first (``pinned``: what the agents fly by, the same slots where
        they are parked, for a fraction of the work)."""
        return assign_slots(np.asarray(positions, dtype=float), np.asarray(parking, bool),
                            self.slots, self.t,
                            PARK_TOLERANCE * self.safety_radius if pinned else 0.0)

    def commands(self, positions, max_speeds, parking, rows: int | None = None,
                 candidates=None):
        """Parking commands of rows ``0..rows-1`` ``(rows, 2)`` [m/s] (zero for rows that are
        not parking), and each row's slot index (-1: none).

        Args:
            positions: ``(M, 2)`` [m]; every row is a neighbour.
            max_speeds: ``(rows,)`` or a scalar [m/s].
            parking: ``(M,)`` bool, the agents that park (see :func:`assign_slots`).
            rows: How many leading rows to command (default all).
            candidates: Each row's own neighbours (see ``Law.commands``), among whom it
                also takes its slot (a host's agents each from its own view); default all.
        """
        pos = np.ascontiguousarray(positions, dtype=float).reshape(-1, 2)
        rows = pos.shape[0] if rows is None else rows
        vm = per_row(max_speeds, rows)
        slot = self.targets(pos, parking, pinned=True)[:rows] if candidates is None else \
            self._own_slots(pos, parking, rows, candidates)
        targets = np.zeros((rows, 3))
        has = slot >= 0
        targets[has, :2] = self.slots[slot[has]]
        targets[has, 2] = 1.0
        reach = self.avoidance_radius + self.safety_radius
        pair_i, pair_j = pairs_within(pos, reach, np.ones(len(pos), bool), rows, candidates)
        return _park(pos, vm, targets, rows, pair_i, pair_j, self.walls, self.gains,
                     PARK_GAIN), slot

    def _own_slots(self, pos, parking, rows: int, candidates) -> np.ndarray:
        """Each parking row's slot, assigned among itself and its own candidates."""
        pair_i, pair_j = candidates
        starts = np.searchsorted(pair_i, np.arange(rows + 1))
        slot = np.full(rows, -1, np.int64)
        for a in np.flatnonzero(parking[:rows]):
            view = np.concatenate([[a], pair_j[starts[a]:starts[a + 1]]])
            slot[a] = self.targets(pos[view], parking[view], pinned=True)[0]
        return slot

    def parked(self, positions, velocities, slot) -> np.ndarray:
        """Whether each agent is parked: within ``PARK_TOLERANCE r_s`` of its slot and
        slower than ``REST_SPEED``."""
        pos = np.atleast_2d(positions)
        ok = slot >= 0
        near = np.zeros(len(pos), bool)
        near[ok] = _lengths(pos[ok] - self.slots[slot[ok]]) <= \
            PARK_TOLERANCE * self.safety_radius
        return near & (_lengths(np.atleast_2d(velocities)) <= REST_SPEED)
