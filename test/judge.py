"""Judging a run from its bag alone, with distances computed here (not by the report code
and not from controller internals)."""

import tempfile
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from scipy.spatial import cKDTree

from vtube_analysis.bag import BagError, read_trajectories, recover


def read_commands(bag, names):
    """Each agent's ``/name/cmd_vel`` as recorded: ``{name: (times since the bag's start
    (K,) [s], linear x, y (K, 2) [m/s])}``."""
    out = {}
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for name in names:
            conns = [c for c in r.connections if c.topic == f"/{name}/cmd_vel"]
            times, commands = [], []
            for conn, t, raw in r.messages(connections=conns):
                msg = r.deserialize(raw, conn.msgtype)
                times.append((t - r.start_time) * 1e-9)
                commands.append((msg.linear.x, msg.linear.y))
            out[name] = (np.array(times), np.array(commands).reshape(-1, 2))
    return out


def _segment_distance(p, a, b):
    ab = b - a
    lam = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + lam[:, None] * ab), axis=1)


def _resample(traj, rate):
    """Each agent's poses, zero-order hold, on a grid at ``rate``: ``(grid, (T, M, 2))``."""
    end = max(traj.times[n][-1] for n in traj.names)
    grid = np.arange(0.0, end, 1.0 / rate)
    pos = np.full((len(grid), len(traj.names), 2), np.nan)
    for a, n in enumerate(traj.names):
        idx = np.searchsorted(traj.times[n], grid, side="right") - 1
        ok = idx >= 0
        pos[ok, a] = traj.positions[n][idx[ok]]
    return grid, pos


def judge_bag(path, rate=100.0):
    """Resample each agent's poses (zero-order hold) at ``rate`` and return ``(traj, passed
    (M,) bool, min pair distance, min boundary distance)`` over agents not yet past the
    finishing line."""
    traj = read_trajectories(path)
    tube = traj.tube
    grid, pos = _resample(traj, rate)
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


def judge_flight(path, rate=100.0, slots=None, blocked_centres=None, cell=0.0):
    """The whole flight judged from the bag, every agent at every time, with distances
    computed here: ``dict`` with ``min_pair`` (any two agents), ``min_walls`` (to the legs
    and the start section, and to the exit area's edges but the finishing line when
    ``slots`` come with an exit polygon: pass ``slots=(polygon, slots)``), ``min_cell``
    (to the nearest blocked cell square, if given: centres ``(K, 2)`` and cell size),
    ``parked`` (agents ending within r_s / 4 of a slot of their own, needs ``r_s`` via
    ``slots``), ``final_speed`` (fastest agent over the last 0.5 s), ``min_start``
    (smallest distance past the start line)."""
    traj = read_trajectories(path)
    tube = traj.tube
    grid, pos = _resample(traj, rate)
    walls = [(tube.left[q], tube.left[q + 1]) for q in range(tube.n_quads)]
    walls += [(tube.right[q], tube.right[q + 1]) for q in range(tube.n_quads)]
    walls.append((tube.left[0], tube.right[0]))
    if slots is not None:
        polygon = np.asarray(slots[0])
        for k in range(len(polygon)):
            a, b = polygon[k], polygon[(k + 1) % len(polygon)]
            ends = np.array([a, b])
            on_finish = any(np.allclose(ends, e, atol=1e-6) for e in (
                np.array([tube.left[-1], tube.right[-1]]),
                np.array([tube.right[-1], tube.left[-1]])))
            if not on_finish:
                walls.append((a, b))
    out = {"min_pair": np.inf, "min_walls": np.inf, "min_cell": np.inf}
    t0 = tube.forward_normals[0]
    every = pos.reshape(-1, 2)
    every = every[~np.isnan(every[:, 0])]
    out["min_start"] = float((every @ t0 - t0 @ tube.left[0]).min())
    for k in range(len(grid)):
        p = pos[k, ~np.isnan(pos[k, :, 0])]
        if len(p) >= 2:
            d = np.linalg.norm(p[:, None] - p[None], axis=2)
            out["min_pair"] = min(out["min_pair"], d[np.triu_indices(len(p), 1)].min())
    if slots is not None:
        out["min_walls"] = float(min(_segment_distance(every, a, b).min() for a, b in walls))
    if blocked_centres is not None:
        # Distance from a point to an axis-aligned square of side `cell`, over the 16
        # nearest centres (the nearest square is among them).
        _, idx = cKDTree(blocked_centres).query(every, k=16)
        d = np.abs(every[:, None, :] - blocked_centres[idx]) - cell / 2.0
        out["min_cell"] = float(np.linalg.norm(np.maximum(d, 0.0), axis=2).min())
    lag = int(round(0.5 * rate))
    out["final_speed"] = float(np.linalg.norm(pos[-1] - pos[-1 - lag], axis=1).max() * rate
                               / lag)
    if slots is not None and len(slots) > 2:
        r_s = slots[2]
        d = np.linalg.norm(pos[-1][:, None] - np.asarray(slots[1])[None], axis=2)
        near = d <= 0.25 * r_s
        out["parked"] = int(min(near.any(axis=1).sum(), near.any(axis=0).sum()))
    out["traj"] = traj
    return out


def recorded_counts(bag, scratch) -> dict:
    """Messages per topic in a bag still being written (from a recovered copy, in a
    temporary directory under ``scratch``, of what is on disk so far); ``{}`` before its
    first chunk is on disk. Tests poll this rather than sleep a fixed time."""
    if not bag.exists():
        return {}
    with tempfile.TemporaryDirectory(dir=scratch) as tmp:
        try:
            recover(bag, Path(tmp) / "bag")
        except BagError:
            return {}  # no MCAP file yet
        with AnyReader([Path(tmp) / "bag"]) as reader:
            counts = {}
            for conn in reader.connections:
                counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
            return counts
