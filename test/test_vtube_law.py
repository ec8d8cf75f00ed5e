"""vtube's own law (``vtube_agent.laws.vtube``): its terms, passing a slow agent with no
circling, every scenario flown safe (judged from the bag), and the guard split's guarantee
on random tubes, each agent guarding from its own noisy view (hypothesis)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from judge import judge_bag, judge_flight, read_commands
from strategies import tubes_and_agents

from vtube_agent.guard import Guard
from vtube_agent.laws import make_law
from vtube_agent.neighbourhood import neighbour_pairs
from vtube_msgs_py.exit_area import boundary_segments
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.tube import Tube, segment_distance
from vtube_sim.batch import simulate
from vtube_sim.bench import wide_swarm
from vtube_sim.campaign import HARSHEST, LOOPS, _told, scenario_files

R_S, R_A = 0.35, 0.7
WIDE = Tube([[0, 3.5], [30, 3.5]], [[0, -3.5], [30, -3.5]])


def _avoidance(law, pos, dt=None):
    """The law's avoidance terms of every row (before the line term and saturation), for
    commands held ``dt``."""
    pos = np.asarray(pos, dtype=float)
    _, k = law.locate(pos)
    pair_i, pair_j = neighbour_pairs(pos, law.reach, np.ones(len(pos), bool))
    return law.avoidance(pos, k, pair_i, pair_j, len(pos), dt)


@pytest.mark.parametrize("dt", [None, 0.02])
def test_without_passing_vtube_is_modified_bit_for_bit(dt):
    """No passing and no hold cap (k_hold 0, or no control period given)."""
    paper = load_scenario("config/paper_sim.yaml")
    rng = np.random.default_rng(3)
    pos = paper.positions + rng.normal(0.0, 0.3, paper.positions.shape)
    still = make_law("vtube", paper.tube, 0.5, 0.8,
                     {"k_pass": 0.0, **({} if dt is None else {"k_hold": 0.0})})
    modified = make_law("modified", paper.tube, 0.5, 0.8)
    assert np.array_equal(still.commands(pos, paper.max_speeds, dt=dt).velocity,
                          modified.commands(pos, paper.max_speeds, dt=dt).velocity)
    tube, pos, vm = wide_swarm(300)  # the k-d tree path
    assert np.array_equal(make_law("vtube", tube, 0.5, 0.8, {"k_pass": 0.0})
                          .commands(pos, vm).velocity,
                          make_law("modified", tube, 0.5, 0.8).commands(pos, vm).velocity)


@pytest.mark.parametrize("k_hold", [1.0, 2.0])
def test_held_for_a_period_a_push_moves_an_agent_at_most_back_to_the_range_edge(k_hold):
    """k_hold: a pair's push apart, held for k_hold control periods, brings the pair at
    most back to r_a + r_s; where the paper's barrier pushes less it is the paper's."""
    paper = make_law("modified", WIDE, R_S, R_A)
    vtube = make_law("vtube", WIDE, R_S, R_A, {"k_pass": 0.0, "k_hold": k_hold})
    reach, dt = R_S + R_A, 0.02
    for r in np.linspace(2 * R_S + 0.01, reach - 1e-4, 40):
        pos = [[10.0, 0.0], [10.0 + r, 0.0]]  # side by side along the tube, j ahead
        theirs, ours = _avoidance(paper, pos)[0], _avoidance(vtube, pos, dt)[0]
        cap = (reach - r) / (k_hold * dt)
        assert ours[1] == 0.0 and ours[0] <= 0.0  # straight back, away from j
        np.testing.assert_allclose(-ours[0], min(-theirs[0], cap), rtol=1e-9)  # rounding
    # At 50 Hz the paper's barrier is stiffer than the hold all through the range (about
    # 140 m/s per metre inside the edge): the cap binds. Held 1 ms (the ideal loop's
    # step), near the edge it does not, and the push is the paper's to the bit.
    edge = [[10.0, 0.0], [10.0 + reach - 1e-4, 0.0]]
    assert -_avoidance(vtube, edge, dt)[0][0] < -_avoidance(paper, edge)[0][0]
    np.testing.assert_array_equal(_avoidance(vtube, edge, 0.001), _avoidance(paper, edge))


@pytest.mark.parametrize("k_hold", [1.0, 2.0])
def test_held_for_a_period_a_wall_pushes_an_agent_at_most_back_to_its_range_edge(k_hold):
    """k_hold caps the keeping barriers too: a leg's push (and the entry's, in the first
    quadrangle), held for k_hold control periods, brings the agent at most back to r_a
    from it; where the paper's barrier pushes less it is the paper's. (In lab_park's bend
    the back row chattered between a neighbour and the leg: the leg's push was the
    paper's, stiffer than the hold.)"""
    from vtube_agent.laws.paper import _commands

    paper = make_law("modified", WIDE, R_S, R_A)
    vtube = make_law("vtube", WIDE, R_S, R_A, {"k_pass": 0.0, "k_hold": k_hold})
    dt, vm = 0.02, 1e4

    def push(law, pos, held):
        """The keeping push alone: the line term cancelled, no saturation at vm."""
        pos = np.array([pos])
        k = law.locate(pos)[1]
        cancel = -vm * law.geometry.t[k]
        return _commands(pos, np.array([vm]), k, np.zeros(1, bool), cancel, 1, law.geometry,
                         law.gains, False, law.keeping_hold(held))[0]
    for d in np.linspace(R_S + 0.01, R_A - 1e-4, 40):
        cap = (R_A - d) / (k_hold * dt)
        for pos, axis, sign in (([10.0, 3.5 - d], 1, -1.0),  # d from the left leg (y = 3.5)
                                ([d, 0.0], 0, 1.0)):  # d past the entry (x = 0)
            theirs, ours = push(paper, pos, None), push(vtube, pos, dt)
            assert ours[1 - axis] == pytest.approx(0.0, abs=1e-9)  # straight away from it
            assert sign * ours[axis] > 0.0
            np.testing.assert_allclose(sign * ours[axis], min(sign * theirs[axis], cap),
                                       rtol=1e-9)
    # Held 1 ms (the ideal loop's step), near the edge the cap does not bind: the paper's
    # push to the bit. The paper's laws never cap.
    edge = [10.0, 3.5 - (R_A - 1e-4)]
    np.testing.assert_array_equal(push(vtube, edge, 0.001), push(paper, edge, None))
    assert -push(vtube, edge, dt)[1] < -push(paper, edge, None)[1]
    assert paper.keeping_hold(dt) == 0.0


def test_a_push_no_stiffer_than_the_hold_chatters_less_and_passes_sooner(tmp_path):
    """lab_park at 50 Hz: with the paper's barrier (k_hold 0) the back row chatters at the
    edge of the avoidance range, its command changing by up to 2 v_m from one period to
    the next; with k_hold 1 the commands change less in all, and the last agent passes
    sooner (14.16 s against 14.96 s when this was written)."""
    lab = load_scenario("config/lab_park.yaml")
    loop = replace(lab.sim, control_rate=50.0, mocap_rate=120.0)
    variation, done = {}, {}
    for k_hold in (0.0, 1.0):
        out = tmp_path / f"k{k_hold:g}"
        s = simulate(replace(lab, controller={**lab.controller, "k_hold": k_hold}), out,
                     progress=False, loop=loop, law="vtube", figures=False)
        traj = read_commands(out / "bag", lab.names)
        variation[k_hold] = sum(
            float(np.abs(np.diff(u[t < s["pass_times"][name]], axis=0)).sum())
            for name, (t, u) in traj.items())
        done[k_hold] = s["completion_time"]
    assert variation[1.0] < 0.8 * variation[0.0]
    assert done[1.0] < done[0.0]


def test_a_neighbour_ahead_turns_the_avoidance_round_it_and_changes_no_distance():
    vtube = make_law("vtube", WIDE, R_S, R_A, {"k_pass": 1.0})
    modified = make_law("modified", WIDE, R_S, R_A)

    def added(pos):
        return _avoidance(vtube, pos) - _avoidance(modified, pos)

    # Straight ahead: the one behind goes round on the left (+y), perpendicular to the
    # pair; the one ahead is flown as the paper flies it.
    pos = np.array([[10.0, 0.0], [10.9, 0.0]])
    extra = added(pos)
    assert extra[0, 1] > 0.1 and extra[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert np.all(extra[1] == 0.0)
    # A little to its right already: round the right; ahead-left of it, along the pair's
    # perpendicular, so no distance of that pair changes.
    for y, sign in ((-0.05, -1.0), (0.05, 1.0)):
        pos = np.array([[10.0, y], [10.9, 0.0]])
        extra = added(pos)
        assert np.sign(extra[0, 1]) == sign
        assert extra[0] @ (pos[0] - pos[1]) == pytest.approx(0.0, abs=1e-12)
    # Beside it, or behind: nothing added.
    assert np.all(added(np.array([[10.0, 0.0], [10.0, 0.9]])) == 0.0)
    # A neighbour beside on the left takes that side: round the right.
    extra = added(np.array([[10.0, 0.0], [10.9, 0.0], [10.0, 0.9]]))
    assert extra[0, 1] < -0.1
    # No room beside the one ahead (a 2 m wide tube): nobody turns.
    narrow = Tube([[0, 1.0], [30, 1.0]], [[0, -1.0], [30, -1.0]])
    pos = np.array([[10.0, 0.0], [10.9, 0.0]])
    assert np.array_equal(_avoidance(make_law("vtube", narrow, R_S, R_A), pos),
                          _avoidance(make_law("modified", narrow, R_S, R_A), pos))


def _pass_times(traj, tube, names):
    """First time each agent is past the finishing line, from the bag [s] (NaN: never)."""
    t_n, c = tube.forward_normals[-1], tube.forward_normals[-1] @ tube.left[-1]
    out = []
    for name in names:
        past = np.flatnonzero(traj.positions[name] @ t_n >= c)
        out.append(traj.times[name][past[0]] if past.size else np.nan)
    return np.array(out)


@pytest.fixture(scope="module")
def slow_agent_runs(tmp_path_factory):
    """config/slow_crowd with its slow agent at 0.2 m/s, over 45 s, with both
    laws (ideal loop)."""
    base = load_scenario("config/slow_crowd.yaml")
    speeds = base.max_speeds.copy()
    speeds[0] = 0.2
    scenario = replace(base, max_speeds=speeds)
    out = {}
    for law in ("modified", "vtube"):
        path = tmp_path_factory.mktemp(law)
        simulate(scenario, path / "run", duration=45.0, law=law, progress=False)
        traj, _, min_pair, min_boundary = judge_bag(path / "run" / "bag")
        out[law] = (scenario, traj, min_pair, min_boundary)
    return out


@pytest.mark.slow
def test_every_fast_agent_gets_past_a_slow_one_within_twice_its_free_flight(
        slow_agent_runs):
    scenario, traj, min_pair, min_boundary = slow_agent_runs["vtube"]
    tube = scenario.tube
    fast = np.arange(1, scenario.n_agents)
    free = (tube.left[-1, 0] - scenario.positions[fast, 0]) / scenario.max_speeds[fast]
    passed = _pass_times(traj, tube, [scenario.names[a] for a in fast])
    assert np.all(passed <= 2.0 * free), (passed, free)
    assert min_pair > 2 * scenario.safety_radius and min_boundary > scenario.safety_radius
    # The paper's law keeps the one right behind the slow one trapped (the equilibrium).
    scenario, traj, _, _ = slow_agent_runs["modified"]
    follower = _pass_times(traj, tube, [scenario.names[1]])[0]
    assert not follower <= 2.0 * free[0]


def _fly(tmp_path, left, right, positions, speeds, law="vtube", duration=40.0):
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump({
        "tube": {"left": left, "right": right},
        "agents": {"safety_radius": R_S, "avoidance_radius": R_A, "positions": positions,
                   "max_speed": speeds},
        "sim": {"dt": 0.001, "duration": duration}}))
    scenario = load_scenario(path)
    simulate(scenario, tmp_path / "run", law=law, progress=False)
    return scenario, judge_bag(tmp_path / "run" / "bag")


def _winding(traj, a, b):
    """How far the pair's relative position turns while both fly, over its range [rad]."""
    end = min(traj.times[a][-1], traj.times[b][-1])
    grid = np.arange(0.0, end, 0.01)
    rel = np.column_stack([np.interp(grid, traj.times[b], traj.positions[b][:, k])
                           - np.interp(grid, traj.times[a], traj.positions[a][:, k])
                           for k in range(2)])
    angle = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    return float(angle.max() - angle.min())


def test_two_agents_head_on_pass_without_circling(tmp_path):
    """One right behind a slower one on the centre line: their relative motion is head-on.
    The fast one gets past, turns round the slow one by half a turn at most and never
    flies backwards."""
    scenario, (traj, passed, min_pair, min_boundary) = _fly(
        tmp_path, [[0, 3.5], [16, 3.5]], [[0, -3.5], [16, -3.5]], [[5.0, 0.0], [3.6, 0.0]],
        [0.4, 1.5])
    slow, fast = scenario.names
    assert passed.all()
    assert _pass_times(traj, scenario.tube, [fast])[0] <= 2.0 * (16 - 3.6) / 1.5
    assert _winding(traj, slow, fast) <= np.pi + 0.05
    assert np.diff(traj.positions[fast][:, 0]).min() > -1e-6
    assert min_pair > 2 * R_S and min_boundary > R_S


def test_four_crossing_into_a_junction_pass_without_circling(tmp_path):
    """A wide entry narrowing into a 2.4 m neck: the fast pair at the outer back corners
    crosses the slow pair's way in front of them to reach the neck."""
    left = [[0, 4.0], [6, 4.0], [10, 1.2], [20, 1.2]]
    right = [[0, -4.0], [6, -4.0], [10, -1.2], [20, -1.2]]
    scenario, (traj, passed, min_pair, min_boundary) = _fly(
        tmp_path, left, right, [[1.0, 3.0], [1.0, -3.0], [3.0, 0.6], [3.0, -0.6]],
        [2.0, 2.0, 0.8, 0.8])
    assert passed.all()
    names = scenario.names
    for a in range(4):
        for b in range(a + 1, 4):
            assert _winding(traj, names[a], names[b]) <= np.pi + 0.05, (a, b)
    assert min_pair > 2 * R_S and min_boundary > R_S


@pytest.mark.slow
@pytest.mark.parametrize("path", scenario_files(Path("config")), ids=lambda p: p.stem)
def test_every_scenario_flown_with_vtube_is_safe_judged_from_the_bag(tmp_path, path):
    scenario = load_scenario(path)
    simulate(scenario, tmp_path / "run", law="vtube", progress=False)
    r_s = scenario.safety_radius
    if scenario.exit_area is None:  # arrived agents fly on out of everyone's way
        _, passed, min_pair, min_walls = judge_bag(tmp_path / "run" / "bag")
    else:  # the whole flight, every pair, to rest in the exit area
        area = scenario.exit_area
        flight = judge_flight(tmp_path / "run" / "bag", slots=(area.polygon, area.slots, r_s))
        passed, min_pair, min_walls = [flight["parked"] == scenario.n_agents], \
            flight["min_pair"], flight["min_walls"]
    assert all(passed)
    assert min_pair > 2 * r_s and min_walls > r_s


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lab_park", "slow_crowd"])
def test_the_harshest_loop_flown_with_vtube_is_safe_judged_from_the_bag(tmp_path, name):
    loop = LOOPS[HARSHEST]
    scenario = load_scenario(f"config/{name}.yaml")
    scenario = replace(scenario, agent=replace(scenario.agent, **_told(loop)))
    simulate(scenario, tmp_path / "run", law="vtube", progress=False,
             loop=replace(scenario.sim, **loop))
    area, r_s = scenario.exit_area, scenario.safety_radius
    flight = judge_flight(tmp_path / "run" / "bag", slots=(area.polygon, area.slots, r_s))
    assert flight["parked"] == scenario.n_agents
    assert flight["min_pair"] > 2 * r_s and flight["min_walls"] > r_s


# ---------------------------------------------------------------- properties (hypothesis)

def _clear(tube, pts, r_s, slack=1e-3):
    """The points that start clear: 2 r_s apart, r_s from every leg and the entry."""
    walls = boundary_segments(tube)
    keep = []
    for i, p in enumerate(pts):
        if segment_distance(p[None], walls).min() > r_s + slack and all(
                np.linalg.norm(p - pts[j]) > 2 * r_s + slack for j in keep):
            keep.append(i)
    return pts[keep]


def _check_clear(tube, pts, r_s):
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    assert d[np.triu_indices(len(pts), 1)].min(initial=np.inf) >= 2 * r_s - 1e-9
    assert segment_distance(pts, boundary_segments(tube)).min() >= r_s - 1e-9


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(tubes_and_agents(), st.floats(0.005, 0.3))
def test_one_guarded_step_of_vtube_keeps_every_pair_and_wall(case, horizon):
    tube, pts, speeds = case
    r_s = 0.3
    pts = _clear(tube, pts, r_s)
    assume(len(pts) >= 1)
    speeds = speeds[:len(pts)]
    law = make_law("vtube", tube, r_s, 0.6, {"k_pass": 1.0})
    guard = Guard(boundary_segments(tube), r_s, split=law.guard_split())
    v = guard.apply(law.commands(pts, speeds).velocity, pts, horizon=horizon)
    _check_clear(tube, pts + horizon * v, r_s)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(tubes_and_agents(), st.floats(0.005, 0.3), st.floats(0.0, 0.05), st.integers(0, 2**31))
def test_each_agent_guarding_from_its_own_noisy_view_keeps_every_pair(case, horizon,
                                                                      uncertainty, seed):
    """The split's guarantee: every agent computes its command and its shares from its
    own estimates (each within ``uncertainty`` of the truth), yet no pair closes past
    ``2 r_s``."""
    tube, pts, speeds = case
    r_s = 0.3
    pts = _clear(tube, pts, r_s + uncertainty)
    assume(len(pts) >= 2)
    speeds = speeds[:len(pts)]
    law = make_law("vtube", tube, r_s, 0.6, {"k_pass": 1.0})
    guard = Guard(boundary_segments(tube), r_s, split=law.guard_split())
    rng = np.random.default_rng(seed)
    moved = pts.copy()
    for a in range(len(pts)):
        errors = rng.normal(size=pts.shape)
        errors *= uncertainty * rng.uniform(0, 1, (len(pts), 1)) / np.maximum(
            np.linalg.norm(errors, axis=1, keepdims=True), 1e-12)
        view = np.roll(pts + errors, -a, axis=0)  # its own row first
        own = law.commands(view, speeds[a:a + 1], rows=1).velocity
        safe = guard.apply(own, view, horizon=horizon,
                           uncertainty=np.full(len(pts), uncertainty))
        moved[a] = pts[a] + horizon * safe[0]
    d = np.linalg.norm(moved[:, None] - moved[None], axis=2)
    assert d[np.triu_indices(len(pts), 1)].min() >= 2 * r_s - 1e-9


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(tubes_and_agents(), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(0.0, 0.05),
       st.integers(0, 2**31))
def test_the_two_views_of_a_pair_never_share_out_more_than_its_gap(case, dx, dy,
                                                                   uncertainty, seed):
    """Two agents close together, each estimating both positions within ``uncertainty``:
    the shares each takes of their gap sum to at most one."""
    tube, pts, _ = case
    pair = np.array([pts[0], pts[0] + [dx, dy]])
    assume(np.all(tube.boundary_distance(pair) > 0.3))
    split = make_law("vtube", tube, 0.3, 0.6).guard_split()
    rng = np.random.default_rng(seed)
    e = np.full(2, uncertainty)
    shares = []
    for me, other in ((0, 1), (1, 0)):
        errors = rng.uniform(-1.0, 1.0, (2, 2)) * uncertainty / np.sqrt(2.0)
        shares.append(split.shares(pair + errors, e, np.array([me]), np.array([other]))[0])
    assert sum(shares) <= 1.0 + 1e-12
