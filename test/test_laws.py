"""The paper's laws: exact agreement of a node's single-agent call and the simulator's swarm
call, the switching regions, the terms' directions, arrival, settings, the law registry, and
properties on random tubes."""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from strategies import tubes_and_agents

from vtube_agent.laws import available_laws, law_class, make_law, velocity_command
from vtube_agent.laws.paper import PaperSettings, check_panel_directions
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.tube import Tube, TubeError

PAPER = load_scenario("config/paper_sim.yaml")


def _law(tube, r_s=0.5, r_a=0.8, name="modified", **settings):
    return make_law(name, tube, r_s, r_a, settings)


LAW = _law(PAPER.tube)


def _distributed(law, positions, speeds):
    return np.array([
        velocity_command(law, positions[i], speeds[i], np.delete(positions, i, 0))
        for i in range(len(positions))])


def _swarm(law, positions, speeds):
    return law.commands(positions, speeds).velocity


@pytest.mark.parametrize("name", ["modified", "panel"])
def test_distributed_and_vectorised_agree_exactly_on_the_paper_start(name):
    law = _law(PAPER.tube, name=name)
    v = _swarm(law, PAPER.positions, PAPER.max_speeds)
    assert np.array_equal(v, _distributed(law, PAPER.positions, PAPER.max_speeds))
    assert np.all(np.isfinite(v))


def test_distributed_and_vectorised_agree_exactly_with_the_kd_tree_path():
    tube = Tube([[0, 6], [30, 6], [60, 8]], [[0, -6], [30, -6], [60, -8]])
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.arange(2, 28, 1.1), np.arange(-5, 5.5, 1.1)), -1)
    positions = grid.reshape(-1, 2) + rng.uniform(-0.02, 0.02, size=(grid.size // 2, 2))
    assert len(positions) > 100
    speeds = rng.uniform(0.5, 2.0, len(positions))
    law = _law(tube)
    v = _swarm(law, positions, speeds)
    assert np.array_equal(v, _distributed(law, positions, speeds))


def test_lone_agent_on_the_centreline_flies_along_t_c_at_max_speed():
    v = velocity_command(LAW, [0.0, 2.0], 1.5, np.zeros((0, 2)))
    np.testing.assert_allclose(v, [1.5, 0.0], atol=1e-12)


def test_keeping_term_pushes_back_towards_the_centre():
    tube = Tube([[0, 1], [10, 1]], [[0, -1], [10, -1]])
    law = _law(tube, 0.2, 0.4)
    near_left = velocity_command(law, [5.0, 0.75], 1.0, [])
    near_right = velocity_command(law, [5.0, -0.75], 1.0, [])
    assert near_left[1] < 0 < near_right[1]
    assert near_left[0] > 0 and near_right[0] > 0
    # Outside the tube (docs/paper-notes.md, item 5) the keeping term dominates and points
    # back inside.
    outside = velocity_command(law, [5.0, 1.3], 1.0, [])
    assert outside[1] < -0.99 and np.linalg.norm(outside) == pytest.approx(1.0)


def test_avoidance_pushes_apart_and_ignores_agents_out_of_range():
    law = _law(Tube([[0, 5], [10, 5]], [[0, -5], [10, -5]]))
    behind = velocity_command(law, [5.0, 0.0], 1.0, [[5.0 + 1.1, 0.0]])
    assert behind[0] < 1.0
    alone = velocity_command(law, [5.0, 0.0], 1.0, [[5.0 + 1.31, 0.0]])
    np.testing.assert_allclose(alone, [1.0, 0.0], atol=1e-12)
    side = velocity_command(law, [5.0, 0.0], 1.0, [[5.0, 1.2]])
    assert side[1] < 0


def test_arrived_agents_fly_on_and_are_ignored():
    tube = PAPER.tube
    past = np.array([35.05, 2.0])
    v = velocity_command(LAW, past, 2.0, [[35.0 + 0.1, 2.4]])
    np.testing.assert_allclose(v, 2.0 * tube.forward_normals[-1])
    # An agent just behind the line ignores one that has crossed, even within reach.
    v_behind = velocity_command(LAW, [34.0, 2.0], 1.0, [past])
    v_alone = velocity_command(LAW, [34.0, 2.0], 1.0, [])
    np.testing.assert_array_equal(v_behind, v_alone)


def test_switching_regions_on_a_hand_made_turn():
    # Straight Q_1, then a left turn of 30 degrees at section 1.
    c30, s30 = np.cos(np.pi / 6), np.sin(np.pi / 6)
    tube = Tube([[0, 2], [5, 2], [5 + 5 * c30 - 2 * s30, 2 + 5 * s30 + 2 * c30]],
                [[0, -2], [5, -2], [5 + 5 * c30 + 2 * s30, -2 + 5 * s30 - 2 * c30]])
    t2 = tube.forward_normals[2]
    # Along t_c,2 the left vertex of section 1 is ahead: T_Q2,b is the wedge on the right.
    assert t2 @ tube.left[1] > t2 @ tube.right[1]
    pts = np.array([[2.0, 0.0],     # Q_1 (a trapezoid): inscribed
                    [5.2, 1.8],     # Q_2 near the left vertex: past p'_sl = p_fl,1: inscribed
                    [5.6, -0.5],    # Q_2 in the wedge behind p'_s,2: bottom
                    [8.0, 1.0],     # deep in Q_2: inscribed
                    [12.0, 6.0]])   # past the finishing line: arrived
    law = _law(tube)
    q, bottom, arrived = law.select(pts)
    np.testing.assert_array_equal(q, [1, 2, 2, 2, 2])
    np.testing.assert_array_equal(bottom, [False, False, True, False, False])
    np.testing.assert_array_equal(arrived, [False, False, False, False, True])
    # In the bottom trapezoid the line term follows t_c,1; in the inscribed one t_c,2.
    v_bottom = velocity_command(law, pts[2], 1.0, [])
    v_ins = velocity_command(law, pts[3], 1.0, [])
    np.testing.assert_allclose(v_bottom, [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(v_ins, t2, atol=1e-9)


def test_select_agrees_with_tube_locate():
    rng = np.random.default_rng(1)
    pts = rng.uniform([-8, -8], [40, 10], size=(3000, 2))
    q, _, arrived = LAW.select(pts)
    located = PAPER.tube.locate(pts)
    np.testing.assert_array_equal(np.where(arrived, PAPER.tube.n_quads + 1, q), located)


@pytest.mark.parametrize("args, message", [
    ((0.5, 0.5, "modified", {}), "must be greater than safety_radius"),
    ((-1, 0.5, "modified", {}), "agents.safety_radius: must be finite"),
    ((0.5, 0.8, "modified", {"k2": float("nan")}), "controller.k2"),
    ((0.5, 0.8, "modified", {"eps_0": -1}), "controller.eps_0"),
    ((0.5, 0.8, "ufo", {}), "controller.law: must be one of"),
    ((0.5, 0.8, "modified", {"k3": "1"}), "controller.k3: must be a"),
    ((0.5, 0.8, "modified", {"gain": 3}), "controller: unknown key 'gain'"),
    ((0.5, 0.8, "modified", {"eps_s": 0.5}), "controller.eps_s: must be <= 0.49"),
])
def test_settings_validation(args, message):
    r_s, r_a, name, settings = args
    with pytest.raises(ValueError, match=message):
        make_law(name, PAPER.tube, r_s, r_a, settings)


def test_registry_holds_the_papers_laws_and_the_baselines():
    assert set(available_laws()) >= {"modified", "panel", "cbf", "orca"}
    assert law_class("modified").Settings is PaperSettings is law_class("panel").Settings
    assert law_class("cbf").name == "cbf"


def test_the_installed_laws_are_looked_up_once_per_process(monkeypatch):
    # Scanning the installed distributions for entry points takes about 20 ms: a
    # container of 25 agents, or a campaign cell, must not pay it once per agent.
    import vtube_agent.laws as laws

    scans = []
    monkeypatch.setattr(laws, "entry_points", lambda **kw: scans.append(kw) or ())
    laws._registry.cache_clear()
    try:
        for _ in range(5):
            make_law("modified", PAPER.tube, 0.5, 0.8)
        assert available_laws()[:3] == ("modified", "panel", "vtube")
        assert len(scans) == 1
    finally:
        laws._registry.cache_clear()  # the real entry points for the other tests


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="position: non-finite"):
        velocity_command(LAW, [np.nan, 0.0], 1.0, [])
    with pytest.raises(ValueError, match="max_speed: must be > 0"):
        velocity_command(LAW, [0.0, 0.0], 0.0, [])
    with pytest.raises(ValueError, match="max_speeds: must all be > 0"):
        LAW.commands(PAPER.positions, -1.0)


def test_commands_report_quadrangle_and_arrival_of_each_agent():
    pts = np.array([[0.0, 2.0], [20.0, 0.0], [36.0, 2.0]])
    out = LAW.commands(pts, 1.0)
    np.testing.assert_array_equal(out.quadrangle, PAPER.tube.locate(pts))
    np.testing.assert_array_equal(out.arrived, [False, False, True])


def test_panel_law_direction_check():
    assert check_panel_directions(PAPER.tube, 0.5, 0.8, PaperSettings()) >= 0
    with pytest.raises(TubeError, match="quadrangle 4: left panel extended by 100 m violates"):
        _law(PAPER.tube, name="panel", panel_extension=100.0)


# ---------------------------------------------------------------- properties (hypothesis)

@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(tubes_and_agents())
def test_commands_are_finite_and_saturated_on_random_tubes(case):
    tube, pts, speeds = case
    v = _swarm(_law(tube, 0.3, 0.6), pts, speeds)
    assert np.all(np.isfinite(v))
    assert np.all(np.linalg.norm(v, axis=1) <= speeds * (1 + 1e-12))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(tubes_and_agents())
def test_front_most_agent_always_moves_forward(case):
    """No deadlock: the agent furthest along t_c of its trapezoid has a positive forward
    speed (its neighbours are all behind it, so avoidance adds to the line term)."""
    tube, pts, speeds = case
    law = _law(tube, 0.3, 0.6)
    # Keep agents whose safety discs are clear of each other and of the legs (Assumption 1).
    keep = []
    for i, p in enumerate(pts):
        if tube.boundary_distance(p[None])[0] > 0.3 and all(
                np.linalg.norm(p - pts[j]) > 0.6 for j in keep):
            keep.append(i)
    assume(keep)
    pts, speeds = pts[keep], speeds[keep]
    q, bottom, arrived = law.select(pts)
    assume(not arrived.any())
    t = np.array([tube.forward_normals[qq - 1] if b else tube.forward_normals[qq]
                  for qq, b in zip(q, bottom, strict=True)])
    progress = (pts * t).sum(axis=1)
    same = (q == q[0]) & (bottom == bottom[0])
    assume(same.all())
    front = int(np.argmax(progress))
    v = _swarm(law, pts, speeds)
    assert v[front] @ t[front] > 0
