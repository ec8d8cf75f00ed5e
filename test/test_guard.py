"""The discrete-time guard against hand computations: each agent closes at most half of a
gap to a neighbour, all of a gap to a leg, within the horizon; nothing changes away from
contact; zero is always allowed."""

import numpy as np
import pytest

from vtube_agent.guard import Guard, _leg_limits, _pair_limit, _project
from vtube_msgs_py.tube import Tube

TUBE = Tube([[0, 3], [20, 3]], [[0, -3], [20, -3]])
GUARD = Guard(TUBE.leg_segments, 0.5)


def test_head_on_approach_is_limited_to_half_the_gap_per_horizon():
    u = GUARD.apply([[2.0, 0.0], [-2.0, 0.0]], [[5.0, 0.0], [6.2, 0.0]], horizon=0.1)
    # gap = 1.2 - 2 r_s = 0.2 m; each may close 0.1 m in 0.1 s: 1 m/s.
    np.testing.assert_allclose(u, [[1.0, 0.0], [-1.0, 0.0]])


def test_only_the_approaching_component_is_cut():
    u = GUARD.apply([[2.0, 1.5]], [[5.0, 0.0], [6.2, 0.0]], horizon=0.1)
    np.testing.assert_allclose(u, [[1.0, 1.5]])


def test_towards_a_leg_the_whole_gap_is_allowed():
    # 0.7 m from the left leg (y = 3): gap 0.2 m, 0.2 m in 0.1 s.
    u = GUARD.apply([[0.0, 3.0]], [[5.0, 2.3]], horizon=0.1)
    np.testing.assert_allclose(u, [[0.0, 2.0]], atol=1e-12)


def test_inside_the_margin_no_approach_but_leaving_is_free():
    u = GUARD.apply([[1.0, 0.0]], [[5.0, 0.0], [5.9, 0.0]], horizon=0.1)
    np.testing.assert_allclose(u, [[0.0, 0.0]], atol=1e-12)
    away = GUARD.apply([[-1.0, 0.0]], [[5.0, 0.0], [5.9, 0.0]], horizon=0.1)
    np.testing.assert_allclose(away, [[-1.0, 0.0]])


def test_away_from_contact_the_command_is_unchanged_bit_for_bit():
    u = np.array([[1.3, -0.7]])
    assert np.array_equal(GUARD.apply(u, [[5.0, 0.0], [9.0, 0.0]], horizon=0.02), u)


def test_several_constraints_hold_at_once():
    rng = np.random.default_rng(4)
    for _ in range(200):
        own = rng.uniform([2, -2], [18, 2])
        others = own + rng.uniform(-1.6, 1.6, (5, 2))
        u = rng.uniform(-3, 3, (1, 2))
        lead = np.vstack([own, others])
        out = GUARD.apply(u, lead, horizon=0.05)[0]
        for other in others:
            gap = np.linalg.norm(other - own) - 1.0
            e = (other - own) / np.linalg.norm(other - own)
            assert e @ out <= max(gap, 0.0) / (2 * 0.05) + 1e-9
        assert np.linalg.norm(out) <= np.linalg.norm(u) + 1e-9


def test_uncertainty_widens_the_margin_and_bad_horizons_are_refused():
    u = GUARD.apply([[2.0, 0.0]], [[5.0, 0.0], [6.2, 0.0]], horizon=0.1,
                    uncertainty=[0.05, 0.05])
    np.testing.assert_allclose(u, [[0.5, 0.0]])  # gap 0.2 - 0.1
    with pytest.raises(ValueError, match="guard horizon: must be > 0"):
        GUARD.apply([[1.0, 0.0]], [[5.0, 0.0]], horizon=0.0)


@pytest.mark.parametrize("response_time", [0.0, 0.1, 0.25])
def test_a_lagging_vehicle_rounds_a_convex_corner_no_nearer_than_r_s(response_time):
    """A corner of the tube that points into it (two legs meeting, as where crowd narrows
    into its neck), flown into at 1 m/s from 7 headings with a first-order lag ``T``,
    each command held 20 ms and the vehicle integrated exactly 20 times a period: it never
    comes within r_s of a leg. The lead point's constraint alone let the vehicle cut the
    corner (by 5 mm at T = 0.1 s, 25 mm at 0.25 s; the crowd, with vtube's law, 0.5 mm)."""
    from vtube_agent.vehicle_model import lag_xy
    from vtube_msgs_py.tube import segment_distance

    legs = np.array([[[-5.0, 2.3], [0.0, 0.0]], [[0.0, 0.0], [5.0, 0.0]]])
    guard, r_s, period, steps = Guard(legs, 0.4), 0.4, 0.02, 20
    nearest = np.inf
    for heading in np.linspace(0.2, 0.8, 7):
        p, v = np.array([-2.0, 0.0]), np.zeros(2)
        wish = np.array([[np.cos(heading), np.sin(heading)]])
        for _ in range(400):
            u = guard.apply(wish, (p + response_time * v)[None], p[None], period)[0]
            for _ in range(steps):
                state = lag_xy(*p, *v, *u, period / steps, response_time)
                p, v = np.array(state[:2]), np.array(state[2:])
                nearest = min(nearest, segment_distance(p[None], legs)[0])
        assert p[0] > 1.0  # it got round the corner (at x = 0)
    assert nearest >= r_s - 1e-9
    assert nearest < r_s + 1e-3  # and it was held at the edge, not kept off it


# ------------------------------------------------------------- the kernel's helpers
def test_a_pairs_limit_is_its_share_of_the_smaller_gap_over_the_horizon():
    """Lead points 1.2 m apart, vehicles 1.1 m apart, uncertainties 0.02 and 0.03 m:
    the gap is 1.1 - 2 r_s - 0.05 = 0.05 m; half of it in 0.1 s is 0.25 m/s, along the
    unit vector between the lead points."""
    lead = np.array([[5.0, 0.0], [5.0 + 1.2 * 0.6, 1.2 * 0.8]])
    now = np.array([[5.0, 0.0], [5.0 + 1.1 * 0.6, 1.1 * 0.8]])
    lim, ux, uy = _pair_limit(lead, now, np.array([0.02, 0.03]), 0.5, 0, 1, 0.1, 0.5, 1.0)
    assert lim == pytest.approx(0.25) and (ux, uy) == pytest.approx((0.6, 0.8))
    # Overlapping: no approach at all; a larger share, more of the gap.
    assert _pair_limit(lead, now, np.array([0.2, 0.2]), 0.5, 0, 1, 0.1, 0.5, 1.0)[0] == 0.0
    assert _pair_limit(lead, now, np.array([0.02, 0.03]), 0.5, 0, 1, 0.1, 0.8,
                       1.0)[0] == pytest.approx(0.4)


def test_a_legs_limit_is_along_the_lead_points_normal_and_its_corner_only_at_an_end():
    legs = np.ascontiguousarray(TUBE.leg_segments)
    left = int(np.argmax(legs[:, :, 1].mean(axis=1)))  # the leg at y = 3
    # Along the leg: lead point 0.8 m from it, vehicle 0.7 m: gap 0.7 - r_s - 0.05.
    lead, now = np.array([[5.0, 2.2]]), np.array([[5.0, 2.3]])
    lim, ux, uy, corner, corner_lim, *_ = _leg_limits(legs, left, lead, now,
                                                      np.array([0.05]), 0.5, 0, 0.1, 1.0)
    assert lim == pytest.approx(1.5) and (ux, uy) == pytest.approx((0.0, 1.0))
    assert not corner and corner_lim == np.inf
    # Beyond the leg's end (x = 20): the nearest point is the end, the corner counts.
    lead, now = np.array([[20.5, 2.0]]), np.array([[20.4, 2.0]])
    lim, ux, uy, corner, corner_lim, nx, ny = _leg_limits(legs, left, lead, now,
                                                          np.zeros(1), 0.5, 0, 0.1, 1.0)
    d_lead, d_now = np.hypot(0.5, 1.0), np.hypot(0.4, 1.0)
    assert lim == pytest.approx((d_now - 0.5) / 0.1)
    assert (ux, uy) == pytest.approx((-0.5 / d_lead, 1.0 / d_lead))
    assert corner and (nx, ny) == pytest.approx((-0.4 / d_now, 1.0 / d_now))
    # The corner's half-plane from the vehicle: its gap less the lead offset along n.
    assert corner_lim == pytest.approx((d_now - 0.5 - 0.1 * nx) / 0.1)


def test_the_projection_keeps_a_feasible_command_and_meets_every_constraint():
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [np.sqrt(0.5), np.sqrt(0.5)]])
    lims = np.array([1.0, 1.0, 1.0])
    assert _project(dirs, lims, 3, 0.5, -2.0) == (0.5, -2.0)  # feasible: as it is
    x, y = _project(dirs, lims, 3, 3.0, 3.0)
    assert (dirs @ [x, y] <= lims + 1e-9).all()
    assert np.hypot(x, y) == pytest.approx(1.0)  # on the diagonal's limit, as near as it can
    # Constraints that cannot all be met but by zero: scaled down to it.
    x, y = _project(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.zeros(2), 2, 2.0, 0.0)
    assert (x, y) == (0.0, 0.0)
    # Only the first ``count`` constraints count.
    assert _project(dirs, np.zeros(3), 0, 3.0, 3.0) == (3.0, 3.0)
