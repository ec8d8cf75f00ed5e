"""Smooth functions, barriers and the panel potential against the paper and finite
differences."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from vtube_agent.barrier import (
    avoidance_gain,
    barrier,
    panel_potential_gradient,
    sigma,
    sigma_paper,
    smooth_saturation,
)

H = 1e-7


def test_sigma_matches_the_papers_coefficients():
    for x in np.linspace(0.8, 1.4, 61):
        assert sigma(x, 1.0, 1.3)[0] == pytest.approx(sigma_paper(x, 1.0, 1.3), abs=1e-12)
    assert sigma(0.5, 1.0, 1.3) == (1.0, 0.0)
    assert sigma(2.0, 1.0, 1.3) == (0.0, 0.0)


@pytest.mark.parametrize("knot", [1.0, 1.3])
def test_sigma_is_c1_at_its_knots(knot):
    below, above = sigma(knot - H, 1.0, 1.3), sigma(knot + H, 1.0, 1.3)
    assert below[0] == pytest.approx(above[0], abs=1e-6)
    assert below[1] == pytest.approx(0.0, abs=1e-5) and above[1] == pytest.approx(0.0, abs=1e-5)


def test_sigma_derivative_matches_finite_differences():
    for x in np.linspace(1.01, 1.29, 15):
        fd = (sigma(x + H, 1.0, 1.3)[0] - sigma(x - H, 1.0, 1.3)[0]) / (2 * H)
        assert sigma(x, 1.0, 1.3)[1] == pytest.approx(fd, rel=1e-5)


@pytest.mark.parametrize("eps_s", [0.1, 1e-3])
def test_s_is_c1_at_its_knots(eps_s):
    x2 = 1.0 + eps_s / math.tan(math.radians(67.5))
    x1 = x2 - math.sin(math.radians(45)) * eps_s
    h = 1e-6 * eps_s
    for knot, slope in ((x1, 1.0), (x2, 0.0)):
        lo, hi = smooth_saturation(knot - h, eps_s), smooth_saturation(knot + h, eps_s)
        assert lo[0] == pytest.approx(hi[0], abs=3 * h)
        assert lo[1] == pytest.approx(slope, abs=1e-4) and hi[1] == pytest.approx(slope, abs=1e-4)
    assert smooth_saturation(0.5, eps_s) == (0.5, 1.0)
    assert smooth_saturation(3.0, eps_s) == (1.0, 0.0)
    mid = 0.5 * (x1 + x2)
    fd = (smooth_saturation(mid + h, eps_s)[0] - smooth_saturation(mid - h, eps_s)[0]) / (2 * h)
    assert smooth_saturation(mid, eps_s)[1] == pytest.approx(fd, rel=1e-4)


@pytest.mark.parametrize("args", [
    (1.0, 1.3, 1.0, 1e-6, 1e-6),   # V_m with r_s = 0.5, r_a = 0.8
    (0.62, 0.8, 1.0, 1e-6, 1e-6),  # V_t with r'_s = 0.62
    (1.0, 1.3, 2.0, 0.05, 0.1),    # large eps: the arc region is wide enough to probe
])
def test_barrier_gradient_matches_finite_differences(args):
    radius, outer, gain, eps, eps_s = args
    xs = np.concatenate([np.linspace(0.05, 0.98, 12) * radius,
                         np.linspace(radius * (1 + 1e-3), outer * 0.999, 12),
                         [radius * (1 + 0.5 * eps_s)]])
    for x in xs:
        # Step well inside the arc of s where x is on it; elsewhere a relative step (the
        # denominator eps x cancels digits, so a tiny step would only measure rounding).
        on_arc = radius <= x <= radius * (1 + eps_s)
        h = 1e-3 * eps_s * radius if on_arc else 1e-6 * x
        fd = (barrier(x + h, *args)[0] - barrier(x - h, *args)[0]) / (2 * h)
        assert barrier(x, *args)[1] == pytest.approx(fd, rel=1e-4, abs=1e-9)


def test_barrier_is_finite_positive_and_vanishes_beyond_outer():
    for x in (-1.0, 0.0, 1e-300, 1e-12, 0.5, 1.0, 1.0 + 1e-9, 1.2, 1.3, 5.0, 1e300):
        v, dv = barrier(x, 1.0, 1.3, 1.0, 1e-6, 1e-6)
        assert math.isfinite(v) and math.isfinite(dv)
        assert v >= 0 and dv <= 0
    assert barrier(1.3, 1.0, 1.3, 1.0, 1e-6, 1e-6) == (0.0, 0.0)
    # Inside the safety distance the barrier is enormous (order 1/eps), never infinite.
    assert barrier(0.9, 1.0, 1.3, 1.0, 1e-6, 1e-6)[0] > 1e5


def test_avoidance_gain():
    r_s, r_a = 0.5, 0.8
    assert avoidance_gain(1.3, r_s, r_a, 1.0, 1e-6, 1e-6) == 0.0
    assert avoidance_gain(2.0, r_s, r_a, 1.0, 1e-6, 1e-6) == 0.0
    for r in (0.1, 0.99, 1.01, 1.2):
        b = avoidance_gain(r, r_s, r_a, 1.0, 1e-6, 1e-6)
        _, dv = barrier(r, 1.0, 1.3, 1.0, 1e-6, 1e-6)
        assert b > 0 and b == pytest.approx(-dv / r)
    assert math.isfinite(avoidance_gain(0.0, r_s, r_a, 1.0, 1e-6, 1e-6))


def _phi(p, a, b, d):
    a, b, p = map(np.asarray, (a, b, p))
    length = np.linalg.norm(b - a)
    e = (b - a) / length
    return quad(lambda x: math.log(np.linalg.norm(p - (a + x * e)) - d), 0, length,
                limit=200, epsabs=1e-12, epsrel=1e-12)[0]


@pytest.mark.parametrize("p", [(0.3, 2.0), (-1.5, 0.2), (2.5, 3.0), (0.0, 1.7), (5.0, -1.0),
                               (0.1, -2.0)])
@pytest.mark.parametrize("d", [0.0, 0.5])
def test_panel_gradient_matches_finite_differences_of_the_integral(p, d):
    a, b = (0.0, -1.0), (0.0, 1.0)
    h = 1e-5
    fd = [(_phi((p[0] + h, p[1]), a, b, d) - _phi((p[0] - h, p[1]), a, b, d)) / (2 * h),
          (_phi((p[0], p[1] + h), a, b, d) - _phi((p[0], p[1] - h), a, b, d)) / (2 * h)]
    g = panel_potential_gradient(p[0], p[1], *a, *b, d)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)


def test_panel_gradient_points_away_and_is_finite_near_the_panel():
    # The figure of the paper's single panel: orthogonal on y = 0, parallel on x = 0.
    gx, gy = panel_potential_gradient(2.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0)
    assert gx > 0 and gy == pytest.approx(0.0, abs=1e-12)
    gx, gy = panel_potential_gradient(0.0, 3.0, 0.0, -1.0, 0.0, 1.0, 0.0)
    assert gx == pytest.approx(0.0, abs=1e-12) and gy > 0
    for p in ((0.1, 0.0), (0.0, 0.0), (0.5, 0.0), (0.0, 1.2)):
        g = panel_potential_gradient(*p, 0.0, -1.0, 0.0, 1.0, 0.5)
        assert all(math.isfinite(c) for c in g)
