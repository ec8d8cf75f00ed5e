"""The whole flight: the entry is a wall, the exit area and its slots, parking without IDs,
landing, and fly_on as it was; runs judged from the bag on the true positions."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import yaml
from judge import judge_flight

from vtube_agent.agent_core import AgentCore
from vtube_agent.flight import Flight
from vtube_agent.hosting import AgentGroup
from vtube_agent.laws import make_law
from vtube_agent.parking import Parking, assign_slots
from vtube_agent.status import Reason
from vtube_msgs_py.exit_area import (
    airspace_distance,
    as_received,
    grid_slots,
    make_exit_area,
)
from vtube_msgs_py.scenario import ScenarioError, load_scenario, scenario_from_dict
from vtube_msgs_py.settings import AgentSettings
from vtube_msgs_py.tube import Tube, TubeError
from vtube_sim import campaign
from vtube_sim.batch import simulate
from vtube_sim.campaign import LOOPS, _told

HARSHEST = LOOPS[campaign.HARSHEST]
R_S, R_A = 0.3, 0.6


def straight(length=12.0, half=3.6):
    return Tube([[0.0, half], [length, half]], [[0.0, -half], [length, -half]])


def rectangle(tube, depth):
    """An exit area on the finishing line of a straight tube, ``depth`` deep."""
    (x, yl), (_, yr) = tube.left[-1], tube.right[-1]
    x, yl, yr = float(x), float(yl), float(yr)
    return [[x, yl], [x, yr], [x + depth, yr], [x + depth, yl]]


def grid(n, x0=1.0, spacing=0.9, half=3.0):
    cols = int(2 * half // spacing) + 1
    return [[x0 + spacing * (k // cols), -half + spacing * (k % cols)] for k in range(n)]


def scenario(n, depth=4.8, slots=None, **agents):
    tube = straight()
    data = {"tube": {"left": tube.left.tolist(), "right": tube.right.tolist()},
            "agents": {"safety_radius": R_S, "avoidance_radius": R_A, "max_speed": 1.0,
                       "positions": grid(n), **agents},
            "sim": {"dt": 0.002, "duration": 80.0}}
    if depth is not None:
        data["exit"] = {"polygon": rectangle(tube, depth)}
        if slots is not None:
            data["exit"]["slots"] = slots
    return data


# ------------------------------------------------------------------------ the exit area
def test_the_default_grid_is_2_r_a_apart_r_a_inside_and_filled_deepest_first():
    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), safety_radius=R_S, avoidance_radius=R_A)
    # 7.2 m wide, 4.8 m deep: 6 columns x 4 rows at 1.2 m, 0.6 m inside every edge.
    assert len(area.slots) == 24
    np.testing.assert_allclose(area.slots[0], [12.0 + 4.2, 3.0])  # deepest, leftmost
    np.testing.assert_allclose(area.slots[-1], [12.0 + 0.6, -3.0])
    depth = area.depth(area.slots)
    assert np.all(np.diff(depth) <= 1e-12)
    assert area.inside_distance(area.slots).min() == pytest.approx(R_A)
    d = np.linalg.norm(area.slots[:, None] - area.slots[None], axis=2)
    assert d[~np.eye(24, dtype=bool)].min() == pytest.approx(2 * R_A)


def test_either_orientation_and_any_first_vertex_give_the_same_area():
    tube = straight()
    poly = rectangle(tube, 4.8)
    a = make_exit_area(tube, poly, avoidance_radius=R_A)
    b = make_exit_area(tube, poly[::-1][1:] + poly[::-1][:1], avoidance_radius=R_A)
    np.testing.assert_array_equal(a.polygon, b.polygon)
    np.testing.assert_array_equal(a.slots, b.slots)


@pytest.mark.parametrize("polygon, message", [
    ([[12, 3.6], [12, -3.6], [16, 0], [14, 0.5], [16, 3.6]], "exit.polygon: not strictly convex"),
    ([[12, 3.6], [12, 0], [16, 0], [16, 3.6]], "exit.polygon: does not hold the finishing "
                                               "line: its right end (12, -3.6) lies on none "
                                               "of its edges"),
    ([[12, 3.6], [12, -3.6], [10, -3.6], [10, 3.6]], "exit.polygon: the finishing line "
                                                     "(12, 3.6, 12, -3.6) does not lie within "
                                                     "one of its edges (or the polygon lies "
                                                     "on the tube's side of it)"),
    ([[12, 5], [12.1, -5], [16, -5], [16, 5]], "exit.polygon: does not hold the finishing "
                                               "line: its left end (12, 3.6)"),
    ([[12, 3.6], [10, 0], [12, -3.6], [16, 0]], "exit.polygon: the finishing line"),
    ([[12, 3.6], [12, -3.6], [14, -3.6], [12.0, 3.6 + 1e-9]], "exit.polygon: not strictly "
                                                              "convex"),
])
def test_a_bad_exit_polygon_is_refused_naming_it(polygon, message):
    with pytest.raises(TubeError, match=None) as err:
        make_exit_area(straight(), polygon, avoidance_radius=R_A)
    assert str(err.value).startswith(message), str(err.value)


def test_an_area_wider_than_the_finishing_line_holds_it_within_one_edge():
    """The edge that holds the line runs on past both its ends: the area is the same whether
    the line's ends are given as vertices or not, its slots fill the whole width, and the
    pieces of that edge beyond the line are walls of the airspace."""
    tube = straight()
    wide = [[12, 7.2], [12, -4.8], [14.4, -4.8], [14.4, 7.2]]
    area = make_exit_area(tube, wide, avoidance_radius=R_A)
    np.testing.assert_array_equal(area.polygon[:2], [[12, 3.6], [12, -3.6]])
    assert len(area.polygon) == 6
    same = make_exit_area(tube, [[12, 7.2], [12, 3.6], [12, -3.6], [12, -4.8], [14.4, -4.8],
                                 [14.4, 7.2]], avoidance_radius=R_A)
    np.testing.assert_array_equal(area.polygon, same.polygon)
    np.testing.assert_array_equal(area.slots, same.slots)
    # 12 m wide, 2.4 m deep: 2 rows of 10 at 1.2 m, the rows beyond the line's ends too.
    assert len(area.slots) == 20
    assert area.slots[:, 1].max() == pytest.approx(6.6) and \
        area.slots[:, 1].min() == pytest.approx(-4.2)
    beyond = np.array([[12.0, 5.0], [12.0, -4.0]])  # on the edge, past the line's ends
    np.testing.assert_allclose(airspace_distance(tube, area, beyond), 0.0, atol=1e-12)
    # The line is no wall: from its middle the nearest wall is the far edge.
    assert airspace_distance(tube, area, [[12.0, 0.0]])[0] == pytest.approx(2.4)
    received, again = as_received(tube, area, R_S, R_A)
    np.testing.assert_allclose(again.polygon, area.polygon, atol=1e-5)
    assert len(again.slots) == 20


def test_24_slots_take_24_agents_and_23_are_refused_in_one_line(tmp_path):
    assert len(scenario_from_dict(scenario(24)).exit_area.slots) == 24
    slots = make_exit_area(straight(), rectangle(straight(), 4.8),
                           avoidance_radius=R_A).slots[:23].tolist()
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(scenario(24, slots=slots))
    assert str(err.value) == "<memory>: exit: 23 slots given for 24 agents; every agent needs one"
    with pytest.raises(ScenarioError, match="exit: 18 slots fit .* for 24 agents"):
        scenario_from_dict(scenario(24, depth=4.7))
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(scenario(24, slots=slots)))
    res = subprocess.run([sys.executable, "-m", "vtube_sim.batch", str(path), "--out",
                          str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr == (f"vtube-batch: error: {path}: exit: 23 slots given for 24 agents; "
                          f"every agent needs one\n")


def test_explicit_slots_too_close_to_an_edge_or_to_each_other_are_refused():
    tube = straight()
    with pytest.raises(TubeError, match=r"slot \(12.3, 0\) is 0.3 m inside"):
        make_exit_area(tube, rectangle(tube, 4.8), [[12.3, 0.0]], avoidance_radius=R_A)
    with pytest.raises(TubeError, match="are 1 m apart; need 2 r_a = 1.2 m"):
        make_exit_area(tube, rectangle(tube, 4.8), [[14, 0], [14, 1]], avoidance_radius=R_A)


def test_park_without_an_exit_area_is_refused_and_auto_flies_on():
    with pytest.raises(ScenarioError, match="agents.on_arrival: 'park' needs an exit area"):
        scenario_from_dict(scenario(4, depth=None, on_arrival="park"))
    assert scenario_from_dict(scenario(4, depth=None)).on_arrival == "fly_on"
    assert scenario_from_dict(scenario(4)).on_arrival == "park"
    assert scenario_from_dict(scenario(4, on_arrival="fly_on")).on_arrival == "fly_on"


def test_assumption_1_counts_the_start_section():
    data = scenario(1, depth=None)
    data["agents"]["positions"] = [[0.25, 0.0]]
    with pytest.raises(ScenarioError, match=r"too close to the tube boundary: distance 0.25"):
        scenario_from_dict(data)


def test_the_airspace_distance_counts_legs_start_and_exit_edges():
    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), avoidance_radius=R_A)
    pts = np.array([[0.2, 0.0], [6.0, 3.0], [16.5, 0.0], [13.0, -3.5], [12.0, 0.0], [-1, 0]])
    np.testing.assert_allclose(airspace_distance(tube, area, pts),
                               [0.2, 0.6, 0.3, 0.1, 3.6, -1.0])
    # Without an exit area, past the finishing line is open space: not judged.
    assert np.isnan(airspace_distance(tube, None, [[13.0, 0.0]])[0])


# -------------------------------------------------------------------------- whose slot
def test_a_parked_agent_keeps_its_slot_when_another_arrives():
    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), avoidance_radius=R_A)
    parked = area.slots[:5]
    newcomer = np.array([[12.1, -3.0]])  # just past the line, below the last parked one
    pos = np.vstack([parked, newcomer])
    slot = assign_slots(pos, np.ones(6, bool), area.slots, area.t)
    np.testing.assert_array_equal(slot, [0, 1, 2, 3, 4, 5])
    # Any row order gives every agent the same slot.
    for perm in (np.arange(6)[::-1], np.array([3, 5, 0, 1, 4, 2])):
        np.testing.assert_array_equal(
            assign_slots(pos[perm], np.ones(6, bool), area.slots, area.t), slot[perm])
    # Only agents that park take part; the others get none.
    mask = np.array([True, True, True, True, True, False])
    assert assign_slots(pos, mask, area.slots, area.t)[-1] == -1
    # What the agents fly by, parked agents pinned to their slots first, gives the same.
    parking = Parking(tube, area, R_S, R_A)
    rng = np.random.default_rng(3)
    settled = np.vstack([parked + rng.uniform(-0.05, 0.05, parked.shape), newcomer])
    for perm in (np.arange(6), np.array([3, 5, 0, 1, 4, 2])):
        np.testing.assert_array_equal(
            parking.targets(settled[perm], np.ones(6, bool), pinned=True), slot[perm])
        np.testing.assert_array_equal(
            parking.targets(settled[perm], np.ones(6, bool)), slot[perm])


def test_a_parked_agent_is_not_sent_away_on_a_near_tie():
    # A parked agent slightly off its slot, on the straight way of a newcomer to a free
    # deeper slot: by least total distance alone the parked agent would fly on to the
    # deeper slot (a near-tie, decided by noise); pinned, it stays.
    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), avoidance_radius=R_A)
    parking = Parking(tube, area, R_S, R_A)
    deep, mine = area.slots[0], area.slots[1]
    way = (mine - deep) / np.hypot(*(mine - deep))
    pos = np.array([mine - 0.05 * way, mine + 2.0 * way])  # parked; the newcomer behind
    assert parking.targets(pos, np.ones(2, bool)).tolist() == [0, 1]
    assert parking.targets(pos, np.ones(2, bool), pinned=True).tolist() == [1, 0]


def test_slot_distances_are_numpys_norm_to_the_bit():
    from vtube_agent.parking import _distances, _lengths

    rng = np.random.default_rng(1)
    for scale in (1e-3, 1.0, 1e3):
        a, b = rng.normal(0, scale, (37, 2)), rng.normal(0, scale, (23, 2))
        assert np.array_equal(_distances(a, b),
                              np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2))
        assert np.array_equal(_lengths(a), np.linalg.norm(a, axis=1))


def test_two_agents_on_one_slot_are_not_pinned_to_it():
    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), avoidance_radius=R_A)
    parking = Parking(tube, area, R_S, R_A)
    pos = np.array([area.slots[0] + [0.02, 0.0], area.slots[0] - [0.02, 0.0],
                    area.slots[1]])
    slot = parking.targets(pos, np.ones(3, bool), pinned=True)
    assert sorted(slot.tolist()) == [0, 1, 2]
    assert slot[2] == 1 and slot.tolist() == parking.targets(pos, np.ones(3, bool)).tolist()


def test_grid_slots_fit_a_trapezoid():
    tube = straight()
    finish = np.array([tube.left[-1], tube.right[-1]])
    poly = np.array([finish[0], finish[1], [16.8, -6.0], [16.8, 6.0]])
    slots = grid_slots(poly, finish, 1.2, 0.6)
    area = make_exit_area(tube, poly, slots, avoidance_radius=R_A)  # its own check holds
    assert len(area.slots) == len(slots) > 24  # wider than the rectangle


def test_a_parked_agent_feels_nothing_and_a_wall_pushes_inwards():
    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), avoidance_radius=R_A)
    parking = Parking(tube, area, R_S, R_A)
    v, slot = parking.commands(area.slots[:3], [1.0] * 3, np.ones(3, bool))
    np.testing.assert_allclose(v, np.zeros((3, 2)), atol=1e-9)
    np.testing.assert_array_equal(slot, [0, 1, 2])
    # 0.35 m from the far edge (x = 16.8): pushed back from it, at full speed.
    v, _ = parking.commands([[16.45, 3.0]], [1.0], np.ones(1, bool))
    assert v[0, 0] < 0 and np.hypot(*v[0]) == pytest.approx(1.0)


# ---------------------------------------------------------------------- flown, judged
def _fly(tmp_path, data, loop=None, name="run"):
    sc = scenario_from_dict(data)
    if loop:
        sc = replace(sc, agent=replace(sc.agent, **_told(loop)))
    summary = simulate(sc, tmp_path / name, progress=False, loop=replace(sc.sim, **(loop or {})))
    area = sc.exit_area
    j = judge_flight(tmp_path / name / "bag",
                     slots=None if area is None else (area.polygon, area.slots, sc.safety_radius))
    return sc, summary, j


def test_24_agents_park_in_24_slots_and_come_to_rest(tmp_path):
    sc, summary, j = _fly(tmp_path, scenario(24))
    assert j["min_pair"] > 2 * R_S
    assert j["min_walls"] > R_S
    assert j["parked"] == 24
    assert j["final_speed"] < 0.05
    # The summary says the same (its own code).
    assert summary["parked"] == 24 and summary["rest_time"] is not None
    assert summary["flight_pair_violation_samples"] == 0
    assert summary["flight_boundary_violation_samples"] == 0
    assert summary["duration"] < 80.0  # it stopped once all were at rest


def packed():
    """Back row r_s + 1 cm ahead of the start line, rows 2 r_s + 2 cm apart."""
    tube = straight(15.0, 3.0)
    pos = [[R_S + 0.01 + r * (2 * R_S + 0.02), -1.86 + c * 0.62 + (0.31 if r % 2 else 0.0)]
           for r in range(3) for c in range(7)]
    pos = [p for p in pos if abs(p[1]) <= 2.6]
    return {"tube": {"left": tube.left.tolist(), "right": tube.right.tolist()},
            "agents": {"safety_radius": R_S, "avoidance_radius": R_A, "max_speed": 1.0,
                       "positions": pos},
            "exit": {"polygon": rectangle(tube, 6.0)},
            "sim": {"dt": 0.002, "duration": 80.0}}


@pytest.mark.parametrize("loop", [None, HARSHEST], ids=["ideal", "harshest"])
@pytest.mark.slow
def test_a_packed_start_never_backs_out_through_the_start_line(tmp_path, loop):
    sc, summary, j = _fly(tmp_path, packed(), loop)
    # The entry is a wall at r_s. In the ideal loop nobody even steps back from where it
    # stood. In the harsh loop a back-row agent may step back within the wall's gap: its
    # law pushes it back from the agent ahead about as hard as the wall pushes it on, and
    # backward commands occur in every realisation; by how much depends on the noise
    # (0 to 1.3 mm of the 1 cm gap in the realisations seen).
    assert j["min_start"] >= (R_S + 0.01 - 1e-9 if loop is None else R_S)
    assert j["min_pair"] > 2 * R_S
    assert j["min_walls"] > R_S
    assert j["parked"] == sc.n_agents and j["final_speed"] < 0.05


@pytest.mark.slow
def test_harshest_loop_parks_without_contact(tmp_path):
    sc, summary, j = _fly(tmp_path, scenario(12), HARSHEST)
    assert j["min_pair"] > 2 * R_S
    assert j["min_walls"] > R_S
    assert j["parked"] == 12 and j["final_speed"] < 0.05


def test_fly_on_and_no_exit_area_fly_as_before(tmp_path):
    """Without an exit area, and with one but fly_on, agents fly the paper's law and, once
    arrived, fly on along t_c,N at their max speed and leave everyone's avoidance."""
    a = _fly(tmp_path, scenario(8, depth=None), name="none")[2]["traj"]
    b = _fly(tmp_path, scenario(8, on_arrival="fly_on"), name="fly_on")[2]["traj"]
    for n in a.names:
        np.testing.assert_array_equal(a.positions[n], b.positions[n])
    # Past the line: straight on at v_m = 1 m/s.
    for n in a.names:
        past = a.positions[n][:, 0] > 12.05
        step = np.diff(a.positions[n][past], axis=0)
        np.testing.assert_allclose(step[:, 1], 0.0, atol=1e-12)
        np.testing.assert_allclose(step[:, 0] / np.diff(a.times[n][past]), 1.0, rtol=1e-9)
    # The law leaves arrived agents out: an agent past the line changes nobody's command.
    law = make_law("modified", straight(), R_S, R_A)
    pos = np.array([[11.8, 0.0], [12.2, 0.3]])
    alone = law.commands(pos[:1], [1.0]).velocity
    np.testing.assert_array_equal(law.commands(pos, [1.0], rows=1).velocity, alone)
    kept = law.commands(pos, [1.0], rows=1, keep_arrived=True).velocity
    assert not np.array_equal(kept, alone)


def test_the_paper_reproduction_is_unchanged(tmp_path):
    summary = simulate(load_scenario("config/paper_sim.yaml"), tmp_path / "paper",
                       progress=False)
    assert summary["completion_time"] == pytest.approx(42.53, abs=1e-9)
    assert summary["min_pair_distance"] == pytest.approx(1.05, abs=1e-9)
    assert summary["min_boundary_distance"] == pytest.approx(0.6591063016515977, abs=1e-12)


# ------------------------------------------------------------------------ one agent
def _core(on_arrival="auto", area=True):
    tube = straight()
    exit_area = make_exit_area(tube, rectangle(tube, 4.8), avoidance_radius=R_A) \
        if area else None
    core = AgentCore("a", 1.0, R_S, R_A, AgentSettings(on_arrival=on_arrival))
    core.set_tube(tube, exit_area)
    return AgentGroup([core]), exit_area


def _step_at(host, t, p, frame):
    host.cores[0].on_own_pose(p, 0.0, "world", 0.0, t)
    host.on_pose_frame(frame, "world", 0.0, t)
    return host.step(t)[0]


def test_an_agent_parks_then_lands_once_and_stays_landed():
    core, area = _core("land")
    p = np.array([12.3, 0.2])
    states, lands = [], 0
    for k in range(1500):
        t = 0.02 * k
        step = _step_at(core, t, p, [p])
        states.append(step.state)
        lands += step.land
        p = p + 0.02 * step.velocity
    assert states[0] == "parking" and states[-1] == "landed" and lands == 1
    np.testing.assert_allclose(p, area.slots[0], atol=0.25 * R_S)
    assert not np.any(step.velocity)


def test_an_agent_told_to_park_waits_without_an_exit_area():
    core, _ = _core("park", area=False)
    step = _step_at(core, 0.0, [1.0, 0.0], [[1.0, 0.0]])
    assert step.state == "waiting" and step.reason is Reason.NO_EXIT_AREA
    assert "needs an exit area" in step.facts["why"]
    assert not np.any(step.velocity)


def test_an_arrived_agent_sees_and_avoids_every_parked_one():
    core, area = _core()
    # Parked agents fill the deepest row; the agent just past the line aims at the next
    # slot, and every parked agent is a neighbour wherever it is.
    frame = np.vstack([area.slots[:6], [[12.3, 0.0]]])
    for k in range(30):
        step = _step_at(core, 0.02 * k, [12.3, 0.0], frame)
    assert step.state == "parking"
    np.testing.assert_allclose(step.slot, area.slots[6])
    assert step.neighbours == 6


def test_an_arrived_agent_without_a_free_slot_stays_and_says_so():
    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), [[15.0, 0.0]], avoidance_radius=R_A)
    core = AgentCore("a", 1.0, R_S, R_A, AgentSettings())
    core.set_tube(tube, area)
    host = AgentGroup([core])
    for k in range(30):  # another agent is parked on the only slot
        step = _step_at(host, 0.02 * k, [12.3, 2.0], [[12.3, 2.0], [15.0, 0.0]])
    assert step.state == "hovering" and step.reason is Reason.NO_FREE_SLOT
    assert step.facts["slots"] == 1
    assert not np.any(step.velocity)


def test_agents_park_from_r_s_before_the_line_and_only_in_the_last_quadrangle():
    sc = load_scenario("config/lab_park.yaml")  # finishing line x = 3, r_s = 0.2 m
    parking = Parking(sc.tube, sc.exit_area, sc.safety_radius, sc.avoidance_radius)
    assert parking.approach == pytest.approx(0.2)
    pos = np.array([[2.79, 0.0], [2.81, 0.0], [2.99, 0.5], [3.0, 0.0], [4.0, 0.4],
                    [1.0, 0.3]])
    np.testing.assert_array_equal(parking.parkers(pos),
                                  [False, True, True, True, True, False])
    # Within r_s of the line's extension but not in the last quadrangle: not a parker (it
    # could not reach a slot through the legs).
    u_turn = Tube([[0.0, 1.0], [4.0, 1.0], [4.0, 3.0], [0.0, 3.0]],
                  [[0.0, -1.0], [6.0, -1.0], [6.0, 5.0], [0.0, 5.0]])
    area = make_exit_area(u_turn, [[0.0, 3.0], [0.0, 5.0], [-3.0, 5.0], [-3.0, 3.0]],
                          avoidance_radius=R_A)
    here = Parking(u_turn, area, R_S, R_A)
    both = np.array([[0.2, 4.0], [0.2, 0.0]])  # quadrangle 3 and quadrangle 1, same depth
    np.testing.assert_array_equal(area.depth(both) > -here.approach, [True, True])
    np.testing.assert_array_equal(here.parkers(both), [True, False])


def test_an_agent_held_before_the_line_by_a_parker_steers_round_it():
    """Where lab_park stood still for good (four agents hosted in one process, 50 Hz): the
    last agent 3 cm before the line, head-on behind the agent bound for the front slot in
    its lane, the two ``r_a + r_s`` apart, each pushing straight at the other. The tube's
    law only pushes on; from ``r_s`` before the line the agent parks: it counts in
    the assignment of slots, which sends the one in its lane deeper, and it flies to its
    own slot by the parking law."""
    sc = load_scenario("config/lab_park.yaml")
    flight = Flight(make_law("modified", sc.tube, sc.safety_radius, sc.avoidance_radius),
                    sc.exit_area)
    pos = np.array([[2.972, 0.5], [3.572, 0.502], [3.804, -0.051], [4.2, -0.5]])
    out = flight.commands(pos, [0.4] * 4)
    assert out.slot[0] >= 0 and sorted(out.slot.tolist()) == [0, 1, 2, 3]
    # The agent in its lane was bound for the front slot there (3.4, 0.4): now a deep one.
    assert sc.exit_area.slots[out.slot[1], 0] == pytest.approx(4.2)
    # Farther back it is not parking yet: the tube's law, straight on.
    pos[0, 0] = 2.3
    out = flight.commands(pos, [0.4] * 4)
    assert out.slot[0] == -1 and sorted(out.slot[1:].tolist()) == [0, 1, 2]


def test_lab_park_hosted_four_per_process_comes_to_rest(tmp_path):
    sc = load_scenario("config/lab_park.yaml")
    loop = replace(sc.sim, **LOOPS["50 Hz"], agents_per_process=4, duration=40.0)
    summary = simulate(sc, tmp_path / "run", progress=False, loop=loop, figures=False)
    j = judge_flight(tmp_path / "run" / "bag", slots=(sc.exit_area.polygon,
                                                      sc.exit_area.slots, sc.safety_radius))
    assert j["parked"] == 4 and j["final_speed"] < 0.05
    assert j["min_pair"] > 2 * sc.safety_radius and j["min_walls"] > sc.safety_radius
    assert summary["rest_time"] is not None and summary["rest_time"] < 30.0


def test_flight_commands_match_the_agent_core_row():
    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), avoidance_radius=R_A)
    flight = Flight(make_law("modified", tube, R_S, R_A), area)
    pos = np.array([[12.4, 0.1], [13.0, 1.5], [11.0, -1.0], [16.2, 3.0]])
    swarm = flight.commands(pos, [1.0] * 4)
    for i in range(4):
        order = [i, *[k for k in range(4) if k != i]]
        one = flight.commands(pos[order], [1.0], rows=1)
        np.testing.assert_allclose(one.velocity[0], swarm.velocity[i], atol=1e-12)
        assert one.slot[0] == swarm.slot[i]


@pytest.mark.parametrize("state", ["parking", "parked", "landed"])
def test_vtube_ctl_status_shows_the_arrival_states(state):
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    from vtube_bringup.ctl import agent_line

    status = DiagnosticStatus(level=DiagnosticStatus.OK, name="vtube_agent: a",
                              message=f"{state} in slot 3", hardware_id="a",
                              values=[KeyValue(key="state", value=state),
                                      KeyValue(key="quadrangle", value="5")])
    line = agent_line("a", status)
    assert line.split()[:3] == ["a", "OK", state]


def test_the_live_view_draws_the_exit_area_and_a_cross_on_each_slot():
    import struct

    from vtube_bringup.foxglove_bridge import STATE_COLOURS, tube_scene
    from vtube_msgs_py.conversions import exit_to_messages, messages_to_exit

    tube = straight()
    area = make_exit_area(tube, rectangle(tube, 4.8), avoidance_radius=R_A)
    # Through the wire form, as the bridge gets it.
    back = messages_to_exit(tube, *exit_to_messages(area, tube.frame_id))
    np.testing.assert_allclose(back.slots, area.slots)
    # The scene (protobuf doubles) holds the exit's far edge and each slot's cross.
    with_exit, without = tube_scene(tube, 0, back).encode(), tube_scene(tube, 0).encode()
    far, arm = struct.pack("<d", 16.8), struct.pack("<d", 16.2 - 0.1)
    assert far in with_exit and far not in without
    assert arm in with_exit and arm not in without
    assert {"parking", "parked", "landed"} <= set(STATE_COLOURS)


@pytest.mark.parametrize("path, line", [
    ("config/paper_sim.yaml", "after the finishing line: nothing stops the agents (no exit "
                              "area: they fly on along t_c,N; add an exit section to park "
                              "them)"),
    ("config/lab_park.yaml", "after the finishing line: park in the exit area, 4 slots for 4 "
                             "agents, filled farthest from the line first"),
])
def test_vtube_tube_says_what_happens_after_the_finishing_line(tmp_path, path, line):
    res = subprocess.run([sys.executable, "-m", "vtube_analysis.tube_check", path, "--out",
                          str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert line in res.stdout.splitlines()
