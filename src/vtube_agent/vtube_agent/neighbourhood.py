"""Which agents are near which: ordered neighbour pairs within a reach (pure maths).

Room: layer 1. One function for the laws and the guard: a dense scan for few agents (in
the same order the compiled kernels sum them, so that a node's single-agent call and the
simulator's swarm call agree bit for bit) and ``scipy.spatial.cKDTree`` beyond that. A host
that commands several agents at once, each seeing its own neighbours, gives each row its
candidates instead (:func:`pairs_within`).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

#: Below this many agents, neighbours come from a dense distance scan; above, a k-d tree.
DENSE_NEIGHBOUR_LIMIT = 48


@njit(cache=True)
def dense_pairs(pos, reach, active, rows):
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


def neighbour_pairs(positions: np.ndarray, reach: float, active: np.ndarray,
                    rows: int | None = None):
    """Ordered pairs ``(i, j)``, ``i < rows``, i != j, both active, ``|p_i - p_j| < reach``
    [m], sorted by i then j.

    Args:
        positions: ``(M, 2)`` [m], contiguous float.
        reach: Pair distance limit [m].
        active: ``(M,)`` bool; inactive agents are in no pair.
        rows: Only pairs whose first agent is below this (default: all).
    """
    m = positions.shape[0]
    rows = m if rows is None else rows
    if rows < m // 4 or m <= DENSE_NEIGHBOUR_LIMIT:
        return dense_pairs(positions, reach, active, rows)
    idx = np.flatnonzero(active)
    pairs = cKDTree(positions[idx]).query_pairs(reach, output_type="ndarray")
    a, b = idx[pairs[:, 0]], idx[pairs[:, 1]]
    dd = positions[a] - positions[b]
    keep = dd[:, 0] * dd[:, 0] + dd[:, 1] * dd[:, 1] < reach * reach  # strict, as dense
    a, b = a[keep], b[keep]
    i, j = np.concatenate([a, b]), np.concatenate([b, a])
    first = i < rows
    i, j = i[first], j[first]
    order = np.lexsort((j, i))
    return i[order], j[order]


@njit(cache=True)
def filter_pairs(pos, cand_i, cand_j, reach, active):
    """The candidate pairs ``(i, j)`` (in their order) with both agents active and
    ``|p_i - p_j| < reach`` [m]: the pairs :func:`dense_pairs` would find among them."""
    keep = np.zeros(cand_i.shape[0], np.bool_)
    r2 = reach * reach
    for p in range(cand_i.shape[0]):
        i, j = cand_i[p], cand_j[p]
        if active[i] and active[j]:
            dx, dy = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
            keep[p] = dx * dx + dy * dy < r2
    return cand_i[keep], cand_j[keep]


def pairs_within(positions: np.ndarray, reach: float, active: np.ndarray, rows: int,
                 candidates=None):
    """:func:`neighbour_pairs`, or, with ``candidates`` ``(pair_i, pair_j)`` (each row's
    own neighbours, sorted by i then j: a host's agents each with their own view), those of
    them within ``reach`` and active."""
    if candidates is None:
        return neighbour_pairs(positions, reach, active, rows)
    return filter_pairs(positions, np.ascontiguousarray(candidates[0], np.int64),
                        np.ascontiguousarray(candidates[1], np.int64), reach,
                        np.ascontiguousarray(active, np.bool_))
