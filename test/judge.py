"""Judging a run from its bag alone, with distances computed here (not by the report code
and not from controller internals)."""

import numpy as np

from vtube_analysis.bag import read_trajectories


def _segment_distance(p, a, b):
    ab = b - a
    lam = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + lam[:, None] * ab), axis=1)


def judge_bag(path, rate=100.0):
    """Resample each agent's poses (zero-order hold) at ``rate`` and return ``(traj, passed
    (M,) bool, min pair distance, min boundary distance)`` over agents not yet past the
    finishing line."""
    traj = read_trajectories(path)
    tube = traj.tube
    end = max(traj.times[n][-1] for n in traj.names)
    grid = np.arange(0.0, end, 1.0 / rate)
    pos = np.full((len(grid), len(traj.names), 2), np.nan)
    for a, n in enumerate(traj.names):
        idx = np.searchsorted(traj.times[n], grid, side="right") - 1
        ok = idx >= 0
        pos[ok, a] = traj.positions[n][idx[ok]]
    t_n = tube.forward_normals[-1]
    crossed = np.nan_to_num(pos @ t_n, nan=-np.inf) >= t_n @ tube.left[-1]
    passed = np.logical_or.accumulate(crossed, axis=0)
    legs = [(tube.left[q], tube.left[q + 1]) for q in range(tube.n_quads)]
    legs += [(tube.right[q], tube.right[q + 1]) for q in range(tube.n_quads)]
    min_pair = min_boundary = np.inf
    for k in range(len(grid)):
        inside = pos[k, ~passed[k] & ~np.isnan(pos[k, :, 0])]
        if len(inside) >= 2:
            d = np.linalg.norm(inside[:, None] - inside[None], axis=2)
            min_pair = min(min_pair, d[np.triu_indices(len(inside), 1)].min())
        if len(inside):
            min_boundary = min(min_boundary,
                               min(_segment_distance(inside, a, b).min() for a, b in legs))
    return traj, passed[-1], min_pair, min_boundary
