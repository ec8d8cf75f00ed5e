"""The discrete-time guard against hand computations: each agent closes at most half of a
gap to a neighbour, all of a gap to a leg, within the horizon; nothing changes away from
contact; zero is always allowed."""

import numpy as np
import pytest

from vtube_agent.guard import Guard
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
