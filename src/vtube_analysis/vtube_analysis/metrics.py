"""How a run is judged: arrival, pair and boundary distances, violation samples, passing
efficiency (pure numpy and scipy, no ROS).

Room: analysis. The one implementation of every metric: the batch simulator, the
launcher's live monitor, ``vtube-report`` and the benchmarks all call these functions.
Arrival is the tube's own rule (``Tube.locate``, Assumption 2).

On a common time grid (zero-order hold of each agent's latest pose):

* an agent has *passed* from the first grid time its position is past the finishing line;
* ``min_pair_distance``: smallest distance between two agents that have not passed;
* ``min_boundary_distance``: smallest signed distance of an agent that has not passed to
  the tube's legs (negative outside).

And over the **whole flight**, from the first pose to the last, every agent (before go, in
the tube, after arrival):

* ``flight_min_pair_distance``: smallest distance between any two agents;
* ``flight_min_boundary_distance``: smallest signed distance to the airspace's walls (the
  legs, the start section, the exit area's edges; ``vtube_msgs_py.exit_area``); without an
  exit area an agent past the finishing line is in open space and not counted;
* ``rest_time``: from when on every agent stays slower than ``REST_SPEED`` to the end,
  and, with an exit area, ``parked``: how many end within ``PARK_TOLERANCE r_s`` of a slot,
  each of its own;
* with a map, ``min_map_clearance``: the smallest distance to an occupied or unknown cell;
* ``never_arrived``: each agent that did not end passed (``fly_on``) or in a slot of its
  own, and why: ``dead`` (the run's own word: its process or its link died), ``outside the
  tube`` (its last pose outside the airspace), ``held up`` (less than ``r_s`` of progress
  along the tube in the last ``REST_END``) or ``still flying``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vtube_msgs_py.exit_area import PARK_TOLERANCE, REST_SPEED, ExitArea, airspace_distance
from vtube_msgs_py.tube import Tube

#: Time a run goes on after every agent has passed [s] (batch and live).
FINISH_MARGIN = 1.0
#: Grid rate of the metrics [Hz].
DEFAULT_RATE = 100.0
#: Speeds are measured over this window [s].
SPEED_WINDOW = 0.1
#: A living agent that has not arrived and makes less than ``r_s`` of progress along the
#: tube in this long is settled (held up for good, or milling in place): once every
#: living agent has arrived or settled, a run ends (batch and live) [s]. Longer than an
#: agent takes to find itself held up (``held_up_after``).
REST_END = 5.0


def settled(tube: Tube, track: np.ndarray, safety_radius: float) -> np.ndarray:
    """Which agents settled over ``track`` ``(K, M, 2)`` [m] (their positions over the last
    ``REST_END``): in the tube, less than ``r_s`` of progress along it (their farthest
    along it less where they were at its start); from ``r_s`` before the finishing line
    on, where agents park and move across, within ``r_s`` of one place."""
    k, m = track.shape[:2]
    return settled_along(tube.progress(track.reshape(-1, 2)).reshape(k, m), track,
                         safety_radius, float(tube.centreline_cumulative[-1]))


def settled_along(progress: np.ndarray, track: np.ndarray, safety_radius: float,
                  length: float) -> np.ndarray:
    """:func:`settled` from the track's progress ``(K, M)`` [m] along a tube ``length`` [m]
    long, already known."""
    stalled = progress.max(axis=0) - progress[0] < safety_radius
    extent = np.ptp(track, axis=0)
    still = np.hypot(extent[:, 0], extent[:, 1]) < safety_radius
    past = progress[-1] >= length - safety_radius
    return np.where(past, still, stalled)


def passed(tube: Tube, positions: np.ndarray, eps_0: float = 0.0) -> np.ndarray:
    """Whether each position ``(M, 2)`` is past the finishing line (Assumption 2)."""
    return tube.locate(positions, eps_0) > tube.n_quads


def min_pair_distance(positions: np.ndarray) -> float:
    """Smallest distance between two of the positions ``(K, 2)`` [m] (inf below two)."""
    if len(positions) < 2:
        return float("inf")
    dist, _ = cKDTree(positions).query(positions, k=2)
    return float(dist[:, 1].min())


def min_boundary_distance(tube: Tube, positions: np.ndarray) -> float:
    """Smallest signed distance of the positions ``(K, 2)`` to the legs [m] (inf if none)."""
    if len(positions) == 0:
        return float("inf")
    return float(tube.boundary_distance(positions).min())


@dataclass
class Snapshot:
    """One instant: who has passed, and the distances among those still in the tube."""

    passed: np.ndarray
    min_pair: float
    min_boundary: float


def snapshot(tube: Tube, positions: np.ndarray, already: np.ndarray | None = None) -> Snapshot:
    """The metrics of one instant; ``already`` marks agents known to have passed."""
    done = passed(tube, positions) | (False if already is None else already)
    inside = positions[~done]
    return Snapshot(done, min_pair_distance(inside), min_boundary_distance(tube, inside))


@dataclass
class RunMetrics:
    """Metrics of a run.

    Attributes:
        names: Agent names ``(M,)``.
        grid: Grid times ``(T,)`` [s].
        positions: ``(T, M, 2)`` [m] (NaN before an agent's first pose).
        in_tube: ``(T, M)`` agent has a pose and has not passed.
        pass_times: ``(M,)`` [s], NaN for an agent that never passed.
        min_pair: ``(T,)`` smallest pair distance among agents in the tube [m] (NaN if < 2).
        min_boundary: ``(T,)`` smallest boundary distance among agents in the tube [m].
        flight_min_pair: ``(T,)`` smallest pair distance among every agent with a pose [m].
        flight_min_boundary: ``(T,)`` smallest distance to the airspace's walls [m].
        speeds: ``(T, M)`` [m/s] over ``SPEED_WINDOW`` (NaN without poses).
        exit_area: The exit area judged against, or None.
        tube: The tube judged against.
    """

    names: list
    grid: np.ndarray
    positions: np.ndarray
    in_tube: np.ndarray
    pass_times: np.ndarray
    min_pair: np.ndarray
    min_boundary: np.ndarray
    flight_min_pair: np.ndarray
    flight_min_boundary: np.ndarray
    speeds: np.ndarray
    exit_area: ExitArea | None = None
    tube: Tube | None = None


def compute_metrics(tube: Tube, names: list, times: dict, positions: dict,
                    rate: float = DEFAULT_RATE,
                    exit_area: ExitArea | None = None) -> RunMetrics:
    """Resample trajectories (per agent: times ``(K,)`` [s], positions ``(K, 2)`` [m]) on a
    grid at ``rate`` [Hz] and compute the metrics (``exit_area``: where agents park)."""
    end = max(times[n][-1] for n in names)
    grid = np.arange(0.0, end + 0.5 / rate, 1.0 / rate)
    m = len(names)
    pos = np.full((grid.size, m, 2), np.nan)
    for a, n in enumerate(names):
        idx = np.searchsorted(times[n], grid + 1e-9, side="right") - 1
        ok = idx >= 0
        pos[ok, a] = positions[n][idx[ok]]
    valid = ~np.isnan(pos[..., 0])
    flat = np.where(valid[..., None], pos, 0.0).reshape(-1, 2)
    passed_now = passed(tube, flat).reshape(grid.size, m) & valid
    ever = np.logical_or.accumulate(passed_now, axis=0)
    first = np.where(ever.any(axis=0), ever.argmax(axis=0), -1)
    pass_times = np.where(first >= 0, grid[np.maximum(first, 0)], np.nan)
    in_tube = valid & ~ever
    boundary = tube.boundary_distance(flat).reshape(grid.size, m)
    min_boundary = np.where(in_tube, boundary, np.inf).min(axis=1)
    min_boundary[~in_tube.any(axis=1)] = np.nan
    min_pair = np.full(grid.size, np.nan)
    flight_pair = np.full(grid.size, np.nan)
    for k in range(grid.size):
        active = pos[k, in_tube[k]]
        if len(active) >= 2:
            min_pair[k] = min_pair_distance(active)
        seen = pos[k, valid[k]]
        if len(seen) >= 2:
            flight_pair[k] = min_pair_distance(seen)
    walls = airspace_distance(tube, exit_area, flat).reshape(grid.size, m)
    walls = np.where(valid & np.isfinite(walls), walls, np.inf).min(axis=1)
    walls[~np.isfinite(walls)] = np.nan
    lag = max(1, int(round(SPEED_WINDOW * rate)))
    speeds = np.full((grid.size, m), np.nan)
    if grid.size > lag:
        speeds[lag:] = np.linalg.norm(pos[lag:] - pos[:-lag], axis=2) / (lag / rate)
    return RunMetrics(names=names, grid=grid, positions=pos, in_tube=in_tube,
                      pass_times=pass_times, min_pair=min_pair, min_boundary=min_boundary,
                      flight_min_pair=flight_pair, flight_min_boundary=walls, speeds=speeds,
                      exit_area=exit_area, tube=tube)


def rest_time(metrics: RunMetrics) -> float | None:
    """The grid time from which on every agent stays slower than ``REST_SPEED`` to the end
    of the run [s], or None (someone still moves at the end)."""
    moving = np.asarray(~(metrics.speeds <= REST_SPEED).all(axis=1))
    if moving[-1:].any() or not metrics.grid.size:
        return None
    last = np.flatnonzero(moving)
    return float(metrics.grid[last[-1] + 1]) if last.size else float(metrics.grid[0])


def parked_count(metrics: RunMetrics, safety_radius: float) -> int | None:
    """How many agents end within ``PARK_TOLERANCE r_s`` of a slot, each its own (None
    without an exit area)."""
    if metrics.exit_area is None or not metrics.grid.size:
        return None
    end = metrics.positions[-1]
    slots = metrics.exit_area.slots
    d = np.linalg.norm(end[:, None] - slots[None], axis=2)
    near = np.where(np.isfinite(d), d, np.inf) <= PARK_TOLERANCE * safety_radius
    return int(min(near.any(axis=1).sum(), near.any(axis=0).sum()))


def arrived_at_end(metrics: RunMetrics, safety_radius: float) -> np.ndarray:
    """Which agents end arrived ``(M,)``: with an exit area, within ``PARK_TOLERANCE r_s`` of
    a slot (its own: the nearest agent to a slot holds it); else passed."""
    if metrics.exit_area is None or not metrics.grid.size:
        return ~np.isnan(metrics.pass_times)
    end = metrics.positions[-1]
    d = np.linalg.norm(end[:, None] - metrics.exit_area.slots[None], axis=2)
    d = np.where(np.isfinite(d), d, np.inf)
    holder = d.argmin(axis=0)  # of each slot
    near = d[holder, np.arange(d.shape[1])] <= PARK_TOLERANCE * safety_radius
    out = np.zeros(len(metrics.names), bool)
    out[holder[near]] = True
    return out


def never_arrived(metrics: RunMetrics, safety_radius: float,
                  dead: dict | None = None) -> dict:
    """``{name: why}`` of the agents that did not arrive (see the module text); ``dead``
    maps the agents the run knows dead to what it knows (``dead: ...``)."""
    dead = dead or {}
    if not metrics.grid.size:
        return {}
    tube = metrics.tube
    if tube is None:
        raise ValueError("never_arrived: the metrics carry no tube")
    done = arrived_at_end(metrics, safety_radius)
    end = metrics.positions[-1]
    outside = airspace_distance(tube, metrics.exit_area, np.nan_to_num(end)) < 0.0
    recent = metrics.positions[metrics.grid >= metrics.grid[-1] - REST_END]
    still = settled(tube, np.nan_to_num(recent), safety_radius)
    out = {}
    for a, name in enumerate(metrics.names):
        if done[a]:
            continue
        if name in dead:
            out[name] = f"dead: {dead[name]}"
        elif np.isnan(end[a, 0]):
            out[name] = "never seen"
        elif outside[a]:
            out[name] = "outside the tube"
        elif still[a]:
            out[name] = "held up"
        else:
            out[name] = "still flying"
    return out


def map_clearance(occupancy, metrics: RunMetrics) -> float:
    """Smallest distance of any agent, at any time, to an occupied or unknown cell of a map
    (``vtube_planning.occupancy.OccupancyMap``) or the map's edge [m], by the planner's
    conservative clearance (a cell's diagonal less than the exact distance); 0 off the
    map."""
    from vtube_planning.planner import clearance_map

    pts = metrics.positions[~np.isnan(metrics.positions[..., 0])]
    if not len(pts):
        return float("inf")
    clearance = clearance_map(occupancy)
    on = occupancy.on_map(pts)
    rows, cols = occupancy.cell_of(pts)
    h, w = clearance.shape
    value = np.where(on, clearance[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)], 0.0)
    return float(value.min())


def _nanmin(values: np.ndarray):
    finite = values[np.isfinite(values)]
    return float(finite.min()) if finite.size else None


def summarize(metrics: RunMetrics, safety_radius: float | None = None,
              compute_time_per_step: float | None = None, extra: dict | None = None,
              origin: float = 0.0, dead: dict | None = None) -> dict:
    """The ``summary.json`` content; pass and completion times count from ``origin`` [s on
    the metrics' grid] (the swarm's ``go``, where there was one); ``dead`` as
    :func:`never_arrived`'s."""
    done = ~np.isnan(metrics.pass_times)
    all_passed = bool(done.all())
    passes = metrics.pass_times - origin
    summary = {
        "agents": len(metrics.names),
        "names": list(metrics.names),
        "passed": int(done.sum()),
        "all_passed": all_passed,
        "completion_time": float(np.nanmax(passes)) if all_passed else None,
        "pass_times": {n: (None if np.isnan(t) else float(t))
                       for n, t in zip(metrics.names, passes, strict=True)},
        "min_pair_distance": _nanmin(metrics.min_pair),
        "min_boundary_distance": _nanmin(metrics.min_boundary),
        "safety_radius": safety_radius,
        "compute_time_per_step": compute_time_per_step,
        "duration": float(metrics.grid[-1]) if metrics.grid.size else 0.0,
    }
    summary["flight_min_pair_distance"] = _nanmin(metrics.flight_min_pair)
    summary["flight_min_boundary_distance"] = _nanmin(metrics.flight_min_boundary)
    rest = rest_time(metrics)
    summary["rest_time"] = None if rest is None else rest - origin
    summary["exit_area"] = metrics.exit_area is not None
    if safety_radius is not None:
        summary["pair_violation_samples"] = int(
            (metrics.min_pair[np.isfinite(metrics.min_pair)] <= 2 * safety_radius).sum())
        summary["boundary_violation_samples"] = int(
            (metrics.min_boundary[np.isfinite(metrics.min_boundary)] <= safety_radius).sum())
        pair, walls = metrics.flight_min_pair, metrics.flight_min_boundary
        summary["flight_pair_violation_samples"] = int(
            (pair[np.isfinite(pair)] <= 2 * safety_radius).sum())
        summary["flight_boundary_violation_samples"] = int(
            (walls[np.isfinite(walls)] <= safety_radius).sum())
        summary["parked"] = parked_count(metrics, safety_radius)
        summary["never_arrived"] = never_arrived(metrics, safety_radius, dead)
    summary.update(extra or {})
    return summary


def centreline_remaining(tube: Tube, point: np.ndarray) -> float:
    """Length of the centreline (polyline of section midpoints) from the projection of
    ``point`` to the finishing line [m]."""
    mid = 0.5 * (tube.left + tube.right)
    seg = np.diff(mid, axis=0)
    length = np.linalg.norm(seg, axis=1)
    lam = np.clip(((point - mid[:-1]) * seg).sum(axis=1) / (length * length), 0.0, 1.0)
    foot = mid[:-1] + lam[:, None] * seg
    k = int(np.argmin(np.linalg.norm(foot - point, axis=1)))
    return float((1.0 - lam[k]) * length[k] + length[k + 1:].sum())


def past_for_good(tube: Tube, times: dict, positions: dict, slow: str) -> dict:
    """When each agent got past the agent ``slow`` for good: per other name, the first of
    ``slow``'s pose times [s] from which its progress along the tube (interpolated to those
    times) stays beyond ``slow``'s; None if it is not past at the last. ``times`` and
    ``positions`` as :class:`~vtube_analysis.bag.Trajectories` holds them."""
    t_slow = np.asarray(times[slow], float)
    s_slow = tube.progress(np.asarray(positions[slow], float))
    out: dict = {}
    for name in times:
        if name == slow:
            continue
        s = np.interp(t_slow, times[name], tube.progress(np.asarray(positions[name], float)))
        behind = np.flatnonzero(s <= s_slow)
        if not len(behind):
            out[name] = float(t_slow[0])
        elif behind[-1] == len(s) - 1:
            out[name] = None
        else:
            out[name] = float(t_slow[behind[-1] + 1])
    return out


def passing_efficiency(tube: Tube, starts: np.ndarray, max_speeds: np.ndarray,
                       pass_times: np.ndarray) -> np.ndarray:
    """Free-flight time along the centreline at max speed over the actual passing time,
    per agent; NaN for an agent that never passed."""
    free = np.array([centreline_remaining(tube, p) for p in starts]) / max_speeds
    return np.where(np.isfinite(pass_times), free / pass_times, np.nan)
