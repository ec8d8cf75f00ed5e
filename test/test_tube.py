"""Tube geometry: hand-computed trapezoids, Propositions 1 and 2, queries, validation."""

import numpy as np
import pytest

from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.tube import Tube, TubeError

SQ17 = np.sqrt(17.0)


@pytest.fixture
def slanted():
    """Q_1 with a vertical start line and a finishing line tilted by atan(1/4)."""
    return Tube([[0, 1], [4, 2]], [[0, -1], [5, -2]])


def test_forward_normals_point_forward(slanted):
    np.testing.assert_allclose(slanted.forward_normals[0], [1, 0])
    np.testing.assert_allclose(slanted.forward_normals[1], np.array([4, 1]) / SQ17)
    np.testing.assert_allclose(slanted.left_normals[0], np.array([1, -4]) / SQ17)
    np.testing.assert_allclose(slanted.right_normals[0], np.array([1, 5]) / np.sqrt(26))


def test_inscribed_and_circumscribed_trapezoids_by_hand(slanted):
    # t_c,1 = (4, 1)/sqrt(17); p_fl,0 = (0, 1) is the forward-most start vertex.
    ins = slanted.inscribed_trapezoid(1)
    np.testing.assert_allclose(ins.sl, [0, 1])
    np.testing.assert_allclose(ins.sr, [10 / 19, -1 - 2 / 19])
    np.testing.assert_allclose(ins.fl, [4, 2])
    np.testing.assert_allclose(ins.fr, [5, -2])
    circ = slanted.circumscribed_trapezoid(1)
    np.testing.assert_allclose(circ.sl, [-8 / 17, 1 - 2 / 17])
    np.testing.assert_allclose(circ.sr, [0, -1])
    for trap in (ins, circ):
        assert trap.t_c @ (trap.sl - trap.sr) == pytest.approx(0.0, abs=1e-12)


def test_bottom_trapezoid_by_hand(slanted):
    bottom = slanted.bottom_trapezoid(1)
    # Bases parallel to section 0 (x = const) through p'_sl = (0, 1) and p'_sr = (10/19, .).
    np.testing.assert_allclose(bottom.t_c, [1, 0])
    np.testing.assert_allclose(bottom.sl, [0, 1])
    np.testing.assert_allclose(bottom.sr, [0, -1])
    np.testing.assert_allclose(bottom.fl, [10 / 19, 1 + 10 / 76])
    np.testing.assert_allclose(bottom.fr, [10 / 19, -1 - 2 / 19])


def test_inscribed_in_quadrangle_in_circumscribed(slanted):
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1, -3], [6, 3], size=(4000, 2))
    in_quad = slanted.contains(pts)
    in_ins = slanted.inscribed_trapezoid(1).contains(pts)
    in_circ = slanted.circumscribed_trapezoid(1).contains(pts)
    in_bottom = slanted.bottom_trapezoid(1).contains(pts)
    assert np.all(in_quad[in_ins]) and np.all(in_circ[in_quad])
    assert np.all(in_quad[in_bottom])
    # Q - T_Qi lies in the bottom trapezoid: where the switching logic uses it.
    assert np.all(in_bottom[in_quad & ~in_ins])
    assert (in_quad & ~in_ins).sum() > 50


def test_proposition_2_straight_joint_has_empty_bottom():
    tube = Tube([[0, 1], [4, 1.5], [8, 1.2]], [[0, -1], [4, -1.5], [8, -1.1]])
    assert tube.bottom_trapezoid(1) is None
    assert tube.bottom_trapezoid(2) is None
    for q in (1, 2):
        ins, circ = tube.inscribed_trapezoid(q), tube.circumscribed_trapezoid(q)
        for a in ("fl", "fr", "sl", "sr"):
            np.testing.assert_allclose(getattr(ins, a), getattr(circ, a))
    np.testing.assert_allclose(tube.inscribed_trapezoid(2).sl, [4, 1.5])
    np.testing.assert_allclose(tube.inscribed_trapezoid(2).sr, [4, -1.5])


def test_revised_safety_radius_matches_proposition_1():
    # Trapezoid with legs of different slopes: left leg rises 1 in 4, right falls 2 in 4.
    tube = Tube([[0, 1], [4, 2]], [[0, -1], [4, -3]])
    trap = tube.inscribed_trapezoid(1)
    cos_l, cos_r = 4 / np.sqrt(17), 4 / np.sqrt(20)
    r_s = 0.3
    assert trap.revised_safety_radius(r_s) == pytest.approx(r_s / min(cos_l, cos_r))
    np.testing.assert_allclose(tube.revised_safety_radii(r_s), [r_s / cos_r])
    # dist(p, leg) = cos(theta) * d_t for points on a cross-section (the proof of Prop. 1).
    for x, y in [(1.0, 0.5), (2.0, -1.2), (3.0, 1.4), (0.5, -0.9)]:
        half = 0.5 * ((1 + x / 4) + (1 + 2 * x / 4))
        mid = 0.5 * ((1 + x / 4) - (1 + 2 * x / 4))
        d_t = half - abs(y - mid)
        dist_l = (np.array([x, y]) - [0, 1]) @ tube.left_normals[0]
        dist_r = (np.array([x, y]) - [0, -1]) @ tube.right_normals[0]
        expected = cos_l * d_t if y > mid else cos_r * d_t
        assert min(dist_l, dist_r) == pytest.approx(expected)
    # At d_t = r'_s on the steeper side the disc just touches the leg.
    x = 2.0
    y = -(1 + 2 * x / 4) + trap.revised_safety_radius(r_s)
    assert (np.array([x, y]) - [0, -1]) @ tube.right_normals[0] == pytest.approx(r_s)


def test_switching_margins_use_the_larger_bottom_radius():
    tube = load_scenario("config/paper_sim.yaml").tube
    r = tube.revised_safety_radii(0.5)
    inscribed, bottom = tube.switching_margins(0.5)
    np.testing.assert_allclose(inscribed, np.maximum(r, np.append(r[1:], 0.0)))
    paper = np.maximum(np.insert(r[:-1], 0, 0.0), r)
    assert np.all(bottom >= paper - 1e-12)
    exact_q2 = tube.bottom_trapezoid(2).revised_safety_radius(0.5)
    assert bottom[1] == pytest.approx(exact_q2) and exact_q2 > paper[1]
    # With the paper's margin a disc centred at d_t = margin in T_Q2,b touches the left leg.
    b2 = tube.bottom_trapezoid(2)
    x = 5.0
    lam = (x - tube.left[1][0]) / tube.left_legs[1][0]
    left_y = tube.left[1][1] + lam * tube.left_legs[1][1]
    p = np.array([x, left_y - paper[1]])
    assert b2.contains(p[None])[0]
    assert tube.boundary_distance(p[None])[0] < 0.5


def test_locate_contains_and_boundary_distance():
    tube = load_scenario("config/paper_sim.yaml").tube
    pts = np.array([[0, 2], [10, 0], [20, 0], [30, 2], [36, 2], [-6, 2], [0, 10]])
    np.testing.assert_array_equal(tube.locate(pts), [1, 2, 3, 4, 5, 1, 1])
    np.testing.assert_array_equal(tube.contains(pts), [1, 1, 1, 1, 0, 0, 0])
    d = tube.boundary_distance(np.array([[0, 2], [0, 10], [35.0, 4.0]]))
    np.testing.assert_allclose(d[0], (5.5 - 2) * 10 / np.sqrt(101), rtol=1e-9)
    assert d[1] < 0
    assert d[2] == pytest.approx(1.0)


def test_locate_eps_0_counts_points_just_before_the_line():
    tube = Tube([[0, 1], [4, 1]], [[0, -1], [4, -1]])
    pts = np.array([[3.995, 0.0], [3.9, 0.0]])
    np.testing.assert_array_equal(tube.locate(pts), [1, 1])
    np.testing.assert_array_equal(tube.locate(pts, eps_0=0.01), [2, 1])


def test_one_point_is_located_as_among_many():
    """An agent locates its own estimate alone (``locate_one``) at every step: the same
    quadrangle and violation as the array rule gives that point, in and around the tube,
    before and past the finishing line, with and without ``eps_0``."""
    tube = load_scenario("config/paper_sim.yaml").tube
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-8, 40, 400), rng.uniform(-10, 10, 400)])
    for eps_0 in (0.0, 0.3):
        q, violation = tube.locate_with_violation(pts, eps_0)
        one = [tube.locate_one(p, eps_0) for p in pts]
        assert [a for a, _ in one] == q.tolist()
        assert [b for _, b in one] == violation.tolist()
    assert set(q.tolist()) == set(range(1, tube.n_quads + 2))  # every case was met


@pytest.mark.parametrize("left, right, message", [
    ([[0, 1]], [[0, -1]], "at least two cross-sections"),
    ([[0, 1], [4, np.nan]], [[0, -1], [4, -1]], "tube.left[1]: non-finite"),
    ([[0, 1], [4, 1]], [[0, -1], [4, -1], [8, -1]], "left has 2 vertices but right has 3"),
    ([[0, 1], [4, 0]], [[0, -1], [4, 0]], "section 1: zero width"),
    ([[0, -1], [4, -1]], [[0, 1], [4, 1]], "quadrangle 1: left and right are swapped"),
    ([[0, 1], [4, -2]], [[0, -1], [4, 2]], "quadrangle 1: left leg (0, 1)-(4, -2) crosses"),
    ([[0, 1], [4, 1], [5, 3]], [[0, -1], [4, -1], [2, -1]], "quadrangle 2: not strictly convex"),
    ([[0, 1], [4, 1], [3, 6]], [[0, -1], [4, -1], [9, 4]], "quadrangle 2: not strictly convex"),
    ([[0, 1], [3.293, 0.707], [4.293, 2.293], [2, 2.5], [-0.293, 0.493]],
     [[0, -1], [4.707, -0.707], [5.707, 3.707], [2, 4.5], [-1.707, 1.907]],
     "quadrangles 1 and 4 overlap or touch"),
    ("nonsense", [[0, -1], [4, -1]], "tube.left: not a list of [x, y] pairs"),
    ([[0, 1, 2], [4, 1, 2]], [[0, -1], [4, -1]], "tube.left: expected a list of [x, y] pairs"),
])
def test_validation_errors_name_the_offender(left, right, message):
    with pytest.raises(TubeError) as err:
        Tube(left, right)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_theorem_2_condition_iii():
    tube = Tube([[0, 1], [4, 0.45], [8, 1]], [[0, -1], [4, -0.45], [8, -1]])
    with pytest.raises(TubeError, match=r"quadrangle 1: half-width r_t = 0\.45 m is not above"):
        tube.check_clearance(0.45, 0.8)
    tube.check_clearance(0.2, 0.4)


def test_steep_legs_against_avoidance_radius():
    tube = Tube([[0, 1], [4, 4]], [[0, -1], [4, -4]])
    with pytest.raises(TubeError, match="revised safety radius r'_s = 0.625 m is not below"):
        tube.check_clearance(0.5, 0.6)


def test_equality_and_hash():
    a = Tube([[0, 1], [4, 1]], [[0, -1], [4, -1]])
    b = Tube([[0, 1], [4, 1]], [[0, -1], [4, -1]])
    c = Tube([[0, 1], [4, 1]], [[0, -1], [4, -1]], frame_id="map")
    assert a == b and hash(a) == hash(b) and a != c
    with pytest.raises(ValueError):
        a.left[0, 0] = 3.0


def test_progress_rises_along_a_tube_that_turns_back_on_itself():
    # A U-turn: every point of the leg back is behind section 1's line too; its progress
    # is that of the quadrangle it is in, rising to the finishing line and past it.
    from vtube_msgs_py.scenario import scenario_from_dict
    from vtube_sim.shapes import u_turn

    scenario = scenario_from_dict(u_turn())
    tube = scenario.tube
    mid = 0.5 * (tube.left + tube.right)
    along = np.concatenate([np.linspace(mid[k], mid[k + 1], 20, endpoint=False)
                            for k in range(tube.n_quads)] + [mid[-1:]])
    progress = tube.progress(along)
    assert np.all(np.diff(progress) > 0.0)
    np.testing.assert_allclose(tube.progress(mid), tube.centreline_cumulative, atol=1e-9)
    # The exit area lies behind the start section's line, past the finishing line.
    slot = np.asarray(scenario.exit_area.slots[0])[None]
    assert tube.progress(slot)[0] > tube.centreline_cumulative[-1]
    # Behind the start: the (negative) distance past it.
    assert tube.progress(np.array([[-0.5, 0.0]]))[0] == pytest.approx(-0.5)
