"""Several agents hosted by one process, stepped together (no ROS).

Room: layer 1 logic behind the agent nodes (``vtube-agent`` hosts one, the container
``vtube-agent-container`` many) and the batch simulator's real-loop agents. An
:class:`AgentGroup` holds the :class:`~vtube_agent.agent_core.AgentCore` of every agent a
process hosts, and owns what they share:

* **one tracker** of every pose in the frames (one per distinct tracker setting, in
  practice one), fed once per frame instead of once per agent; each agent picks its
  neighbours from it at each step (:func:`neighbour_masks`);
* **one law, flight and guard** for the agents that fly the same tube (its ``laws``, each
  core's ``shared``; no process-global cache), built once for the host;
* **one step** (:meth:`AgentGroup.step`): each agent's checks (``AgentCore.begin``), then
  one law call and one guard call with a row per agent that flies, each row seeing only
  its own neighbours (:func:`fly`), then each its Step (``AgentCore.finish``, ``end``).

Each agent keeps its own own-model, failsafes, gates, notes and Step: an agent hosted with
others gets exactly the commands it gets alone, fed the same inputs
(``test/test_hosting.py``).
"""

from __future__ import annotations

import math

import numpy as np

from vtube_agent.agent_core import AgentCore, Plan
from vtube_agent.arrays import per_row
from vtube_agent.detour import PLANS_PER_STEP, detour, stopped_ahead, way_round
from vtube_agent.flight import Flight
from vtube_agent.guard import smallest_gaps
from vtube_agent.status import Reason, Step
from vtube_agent.tracker import NeighbourTracker
from vtube_msgs_py.exit_area import make_exit_area
from vtube_msgs_py.settings import AgentSettings
from vtube_msgs_py.tube import Tube


class AgentGroup:
    """The agents of one host.

    Args:
        cores: Their cores; agents with the same tracker settings share one tracker.

    Raises:
        ValueError: two agents with one name, or no agent.
    """

    def __init__(self, cores: list[AgentCore]):
        if not cores:
            raise ValueError("a host needs at least one agent")
        names = [c.name for c in cores]
        if len(set(names)) != len(names):
            twice = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"agent names: each once, got {', '.join(twice)} twice")
        self.cores = list(cores)
        #: Laws, flights and guards by tube, for all its agents (``AgentCore.set_tube``).
        self.laws: dict = {}
        for core in self.cores:
            core.join(self.laws)
        self._track()

    def _track(self) -> None:
        """New trackers: one for the agents with the same tracker settings."""
        by_settings: dict = {}
        for core in self.cores:
            by_settings.setdefault(core.tracker_settings(), []).append(core)
        #: Each tracker with the cores that share it.
        self.sharing: list[tuple[NeighbourTracker, list[AgentCore]]] = [
            (cores[0].make_tracker(), cores) for cores in by_settings.values()]
        self._tracker_of = {id(core): tracker for tracker, cores in self.sharing
                            for core in cores}

    def tracker(self, core: AgentCore) -> NeighbourTracker:
        """The tracker an agent of the group sees its neighbours in."""
        return self._tracker_of[id(core)]

    def reset_flight(self) -> None:
        """Every agent's flight starts now (``AgentCore.reset_flight``), with new trackers."""
        for core in self.cores:
            core.reset_flight()
        self._track()

    def __len__(self) -> int:
        return len(self.cores)

    def on_pose_frame(self, positions, frame_id: str, age: float, received: float) -> None:
        """Every agent's position ``(K, 2)`` [m] in one anonymous frame (a ``PoseArray``),
        measured age [s], receive time [s]: each agent checks it and reports what is wrong;
        it is tracked once per tracker (non-finite entries dropped). Each agent is among
        them: at each step the track nearest its own position within ``r_s`` is the agent
        itself, and the others within reach are its neighbours."""
        positions = np.asarray(positions, dtype=float).reshape(-1, 2)
        bad = int((~np.isfinite(positions).all(axis=1)).sum())
        for tracker, cores in self.sharing:
            captures = [c.frame_capture(frame_id, age, received, bad) for c in cores]
            capture = next((c for c in captures if c is not None), None)
            if capture is not None:
                tracker.observe_frame(capture, positions)

    def on_neighbour_pose(self, key: str, position, frame_id: str, age: float,
                          received: float) -> None:
        """One body's position from its own topic ``key`` (an agent's own, its
        ``own_key``, is tracked but never its neighbour): each agent checks it; it is
        tracked once per tracker, and a jump is noted by all that share it."""
        for tracker, cores in self.sharing:
            usable = [c for c in cores if c.usable(position, frame_id, received, key)
                      is not None]
            if not usable:
                continue
            if not tracker.observe_keyed(key, usable[0].capture_time(age, received),
                                         np.asarray(position, dtype=float)):
                for c in cores:
                    c.note_track_jump(key, tracker.gate, received)

    def reject(self, reason: str, now: float) -> None:
        """An input of the whole host could not be used: every agent reports it."""
        for core in self.cores:
            core.reject(reason, now)

    def step(self, now, which=None) -> list[Step]:
        """The Steps of the agents ``which`` (indices; default all) at ``now`` [s]: one
        instant, or one per agent stepped (the batch simulator's, between deliveries).
        Each its checks, then one law call and one guard call for all that fly with the
        same tube, law and tracker (their rows: each agent's own estimate, then its
        neighbours, carried to its own instant), then each its Step. Every agent gets
        exactly what it gets stepped alone."""
        cores = self.cores if which is None else [self.cores[k] for k in which]
        times = per_row(now, len(cores))
        results: list = [core.begin(float(t)) for core, t in zip(cores, times, strict=True)]
        batches: dict = {}
        for k, result in enumerate(results):
            if isinstance(result, Plan):
                flying = result.flying
                batches.setdefault((id(flying.flight), id(flying.guard),
                                    id(self.tracker(result.core))), []).append(k)
        for ks in batches.values():
            # Each row planned for the moment its vehicle will act: its own estimate and
            # the neighbours' carried there (command_latency after the step).
            plans = [results[k] for k in ks]
            acting = times[ks] + np.array([p.core.settings.command_latency for p in plans])
            for k, step in zip(ks, fly(plans, acting, self.tracker(plans[0].core)),
                               strict=True):
                results[k] = step
        return [core.end(result, float(t))
                for core, result, t in zip(cores, results, times, strict=True)]

    def neighbour_mask(self, core: AgentCore, own_position, now: float) -> np.ndarray:
        """Which of its tracker's fresh estimates at ``now`` [s] are ``core``'s neighbours
        at ``own_position`` ``(2,)`` [m] (see :func:`neighbour_masks`)."""
        if core.flight is None:
            raise ValueError(f"{core.name}: no tube yet, so no neighbours")
        tracker = self.tracker(core)
        views = tracker.views([now])
        mask = neighbour_masks([core], core.flight, tracker,
                               np.asarray(own_position, float)[None], views.position,
                               views.fresh)[0]
        return mask[views.fresh[0]]


def neighbour_masks(cores: list[AgentCore], flight: Flight, tracker: NeighbourTracker,
                    own_positions: np.ndarray, position: np.ndarray,
                    fresh: np.ndarray) -> np.ndarray:
    """``(len(cores), n)``: which of the shared tracker's ``n`` tracks are each agent's
    neighbours now (``position`` ``(len(cores), n, 2)`` and ``fresh``: the tracks carried to
    each agent's instant). Fresh; not itself (its own key; among anonymous tracks, the one
    nearest its own position ``own_positions[a]`` within ``r_s``); within ``track_range``,
    or, where agents park, past the finishing line (whose slot is whose depends on all of
    those); and not arrived where arrived agents leave the tube. The cores share
    ``flight``."""
    rows, n = fresh.shape
    if n == 0:
        return np.zeros((rows, 0), bool)
    d = np.hypot(position[:, :, 0] - own_positions[:, 0, None],
                 position[:, :, 1] - own_positions[:, 1, None])
    anonymous = tracker.anonymous
    mask = fresh.copy()
    if not anonymous.all():
        column = {key: c for c, key in enumerate(tracker.keys) if key is not None}
        for a, core in enumerate(cores):
            if core.own_key in column:
                mask[a, column[core.own_key]] = False
    if anonymous.any():
        masked = np.where(anonymous[None] & fresh, d, np.inf)
        nearest = np.argmin(masked, axis=1)
        mine = masked[np.arange(rows), nearest] < np.array([c.safety_radius for c in cores])
        mask[np.flatnonzero(mine), nearest[mine]] = False
    near = d <= np.array([c.track_range for c in cores])[:, None]
    flat = position.reshape(-1, 2)
    if flight.parking is not None:  # agents that park stay everyone's neighbours
        near |= flight.parking.parkers(flat).reshape(rows, n)
    else:
        tube = flight.law.tube
        near &= (tube.locate(flat, flight.law.arrival_tolerance) <= tube.n_quads).reshape(
            rows, n)
    return mask & near


def _instants(times: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray]:
    """The distinct ``(instant, neighbour speed)`` of the rows, as ``(instants, speeds,
    each row's among them)`` (``np.unique``, without its sort where every agent has one
    neighbour speed and the times come in order: one instant for a host, a batch run's
    steps in the order they were taken)."""
    if len(times) < 2 or ((speeds[1:] == speeds[0]).all() and
                          (times[1:] >= times[:-1]).all()):
        change = np.concatenate([[True], times[1:] != times[:-1]])
        return times[change], speeds[change], np.cumsum(change) - 1
    pairs, block = np.unique(np.column_stack([times, speeds]), axis=0, return_inverse=True)
    return pairs[:, 0].copy(), pairs[:, 1].copy(), block.reshape(-1)


def fly(plans: list[Plan], times: np.ndarray, tracker: NeighbourTracker) -> list[Step]:
    """The law and the guard for plans that share a flight, a guard and ``tracker``, each
    at its instant ``times[a]`` [s]: the agents' own rows, then the tracks they see (a
    track seen at two instants is two rows)."""
    first = plans[0].core
    flight, guard = plans[0].flying.flight, plans[0].flying.guard
    # The tracks at each distinct instant (and neighbour speed, for late tracks); each
    # row's at its own.
    instants, stale, block = _instants(times, np.array([p.core.neighbour_speed
                                                        for p in plans]))
    views = tracker.views(instants, stale)
    rows, n = len(plans), views.fresh.shape[1]
    own_positions = np.array([p.own.position for p in plans])
    masks = neighbour_masks([p.core for p in plans], flight, tracker, own_positions,
                            views.position[block], views.fresh[block])
    pair_i, column = np.nonzero(masks)
    # A track seen at one instant is one row whoever sees it; seen at two, two rows.
    flat = block[pair_i] * n + column
    used = np.zeros(len(instants) * n, bool)
    used[flat] = True
    seen = np.flatnonzero(used)
    pair_j = rows - 1 + np.cumsum(used)[flat]
    lead = np.vstack([np.array([p.own.lead for p in plans]), views.lead.reshape(-1, 2)[seen]])
    current = np.vstack([own_positions, views.position.reshape(-1, 2)[seen]])
    uncertainty = np.concatenate([[p.own.uncertainty for p in plans],
                                  views.uncertainty.reshape(-1)[seen]])
    arrived = np.zeros(len(lead), bool)
    arrived[:rows] = [p.core.arrived for p in plans]
    speeds = np.array([p.speed for p in plans])
    # Each row's velocity: the agents' own estimates, then the tracks' fitted velocities.
    velocities = np.vstack([np.array([p.own.velocity for p in plans]),
                            views.velocity[seen % n]])
    bias = _detours(plans, times, lead, velocities, pair_i, pair_j, flight.law.takes_bias)
    if flight.law.neighbour_lists:
        planned = flight.commands(lead, speeds, rows=rows, arrived=arrived,
                                  dt=first.control_period, candidates=(pair_i, pair_j),
                                  bias=bias)
        nominal, slots = planned.velocity, planned.slot
    else:  # a law with state or its own neighbour search: one agent at a time
        nominal, slots = np.zeros((rows, 2)), np.full(rows, -1, np.int64)
        # Laws that use velocities (ORCA) get the estimates, and the period as their step.
        for a in range(rows):
            view = np.concatenate([[a], pair_j[pair_i == a]])
            one = flight.commands(lead[view], speeds[a:a + 1], rows=1,
                                  arrived=arrived[view], velocities=velocities[view],
                                  dt=plans[a].core.control_period)
            nominal[a], slots[a] = one.velocity[0], one.slot[0]
    velocity = nominal
    guarded = np.array([p.core.settings.guard for p in plans])
    horizons = [0.0] * rows
    if guarded.any():
        horizon = np.array([p.core.guard_horizon for p in plans])
        safe = guard.apply(nominal, lead, current, horizon,
                           inside=np.array([p.inside for p in plans]),
                           uncertainty=uncertainty, candidates=(pair_i, pair_j))
        velocity = np.where(guarded[:, None], safe, nominal)
        horizons = np.where(guarded, horizon, 0.0).tolist()
    gaps = smallest_gaps(rows, first.safety_radius, lead, current, uncertainty, pair_i,
                         pair_j).tolist() \
        if any(p.core.reports_gap for p in plans) else [math.nan] * rows
    steps = []
    counts = masks.sum(axis=1).tolist()
    for a, plan in enumerate(plans):
        plan.info.update(neighbours=counts[a], estimate=plan.own.position,
                         uncertainty=plan.own.uncertainty, horizon=horizons[a], gap=gaps[a])
        steps.append(plan.core.finish(plan, velocity[a], nominal[a], int(slots[a])))
    return steps


def _detours(plans: list[Plan], times: np.ndarray, lead: np.ndarray, velocities: np.ndarray,
             pair_i: np.ndarray, pair_j: np.ndarray, steer: bool) -> np.ndarray | None:
    """Which plans are held up (``vtube_agent.detour.HeldUp``: behind a stopped
    neighbour), noted in their status, and (where the law takes a
    bias, ``steer``) their detours ``(rows, 2)`` [m/s]; None where none is. An agent is
    judged on its own planned position (row ``a`` of ``lead``, each row's velocity in
    ``velocities``) at its acting instant, only while it flies the tube. At most
    ``PLANS_PER_STEP`` ways are planned a step, in the plans' order."""
    rows = len(plans)
    bias = None
    judged = []  # the plans flying the tube, watched; the others' watches cleared
    for a, plan in enumerate(plans):
        if plan.core.held.window > 0.0 and not plan.core.arrived and plan.inside:
            judged.append(a)
        else:
            plan.core.held.clear()
    if not judged:
        return None
    tube = plans[0].flying.law.tube  # the plans share a flight
    progress = tube.progress(lead[:rows])
    quads = np.clip(tube.locate(lead[:rows]), 1, tube.n_quads)
    stopped = stopped_ahead(
        lead, velocities, pair_i, pair_j, tube.forward_normals[quads - 1],
        np.array([2.0 * (p.core.avoidance_radius + p.core.safety_radius) for p in plans]),
        np.array([p.core.held.stopped_speed for p in plans]))
    budget = PLANS_PER_STEP
    for a in judged:
        plan = plans[a]
        core, law = plan.core, plan.flying.law
        held = core.held
        now = float(times[a])
        since = held.observe(now, float(progress[a]), bool(stopped[a]))
        if since is None:
            continue
        others = lead[pair_j[pair_i == a]]
        side = "none"
        if steer:
            if held.plan_due(now) and budget > 0:
                budget -= 1
                held.planned = now
                held.way = way_round(lead[a], others, tube, core.safety_radius,
                                     core.avoidance_radius, core.track_range)
            if held.planned == -math.inf:  # its turn to plan has not come yet
                side = "planning"
            else:
                velocity, side = detour(lead[a], others, tube, core.safety_radius,
                                        core.avoidance_radius, plan.speed,
                                        law.pair_gain, held.way)
                if bias is None:
                    bias = np.zeros((rows, 2))
                bias[a] = velocity
        plan.note(Reason.HELD_UP, {"held_for": now - since + held.window,
                                   "blockers": len(others), "side": side}, "held_up")
    return bias


def warm_up(law: str = "modified", law_settings: dict | None = None) -> None:
    """Run every compiled function of a flying step once (numba compiles, or loads from its
    cache, on first call: seconds, which must not happen mid-flight). A node calls this
    before it flies; the launcher before it starts the agents, so their cache is filled."""
    tube = Tube([[0.0, 3.0], [20.0, 3.0]], [[0.0, -3.0], [20.0, -3.0]])
    area = make_exit_area(tube, [[20.0, 3.0], [20.0, -3.0], [26.0, -3.0], [26.0, 3.0]],
                          safety_radius=0.3, avoidance_radius=0.6)
    for x in (2.0, 20.5):  # in the tube, and parking past the finishing line
        core = AgentCore("warm_up", 1.0, 0.3, 0.6, AgentSettings(response_time=0.1), law,
                         law_settings)
        core.set_tube(tube, area)
        group = AgentGroup([core])
        for k in range(6):
            t = 0.01 * k
            core.on_own_pose([x + 0.01 * k, 0.0], 0.0, tube.frame_id, 0.0, t)
            group.on_pose_frame([[x + 0.01 * k, 0.0], [x + 0.7, 0.1], [x, 0.7]],
                                tube.frame_id, 0.0, t)
            group.on_neighbour_pose("/warm_up/pose", [x + 1.0, -0.6], tube.frame_id, 0.0, t)
            group.step(t)


__all__ = ["AgentGroup", "fly", "neighbour_masks", "warm_up"]
