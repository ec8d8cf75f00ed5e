"""Smooth functions and barrier functions of the paper (pure numpy, no ROS).

Room: layer 1, pure maths. Every function is elementwise on numpy arrays (or scalars),
returns new arrays and is finite for every finite input (NOTES items 4 and 5).
"""

from __future__ import annotations

import numpy as np

_SQRT2 = np.sqrt(2.0)

#: Distances are clamped to at least this before dividing by them [m] (NOTES item 5).
MIN_DISTANCE = 1e-9


def sigma(x, d1: float, d2: float):
    """Eq. (zerofunction): 1 for ``x <= d1``, 0 for ``x >= d2``, a cubic in between.

    The cubic ``A x^3 + B x^2 + C x + D`` of the paper is the cubic Hermite step with zero
    slope at both knots, evaluated here as ``(1 - y)^2 (1 + 2 y)`` with
    ``y = (x - d1) / (d2 - d1)``.

    Returns:
        ``(sigma, dsigma/dx)``.
    """
    if not np.all(np.asarray(d2) > np.asarray(d1)):
        raise ValueError(f"sigma: needs d1 < d2, got d1={d1}, d2={d2}")
    y = np.clip((np.asarray(x, dtype=float) - d1) / (d2 - d1), 0.0, 1.0)
    one_minus = 1.0 - y
    return one_minus * one_minus * (1.0 + 2.0 * y), -6.0 * y * one_minus / (d2 - d1)


def sigma_paper(x, d1: float, d2: float):
    """Eq. (zerofunction) with the paper's coefficients A, B, C, D (for tests)."""
    x = np.asarray(x, dtype=float)
    den = (d1 - d2) ** 3
    a, b = -2.0 / den, 3.0 * (d1 + d2) / den
    c, d = -6.0 * d1 * d2 / den, d2 * d2 * (3.0 * d1 - d2) / den
    mid = ((a * x + b) * x + c) * x + d
    return np.where(x <= d1, 1.0, np.where(x >= d2, 0.0, mid))


def smooth_saturation(x, eps_s: float):
    """Eq. (sat): ``s(x, eps_s)``, equal to x up to ``x_1``, 1 from ``x_2``, a circular arc
    in between, with ``x_2 = 1 + eps_s / tan(67.5 deg)`` and ``x_1 = x_2 - sin(45 deg) eps_s``.

    Returns:
        ``(s, ds/dx)``.
    """
    x = np.asarray(x, dtype=float)
    x2 = 1.0 + (_SQRT2 - 1.0) * eps_s  # 1 / tan(67.5 deg) = sqrt(2) - 1
    x1 = x2 - eps_s / _SQRT2
    dz = np.clip(x, x1, x2) - x2
    root = np.sqrt(eps_s * eps_s - dz * dz)  # >= eps_s / sqrt(2) on [x1, x2]
    value = np.where(x <= x1, x, np.where(x >= x2, 1.0, 1.0 - eps_s + root))
    slope = np.where(x <= x1, 1.0, np.where(x >= x2, 0.0, -dz / root))
    return value, slope


def barrier(x, radius: float, outer: float, gain: float, eps: float, eps_s: float):
    """The barrier of eqs. (Vmij) and (Vti) and its derivative in x.

    ``V(x) = gain * sigma(x, radius, outer) / ((1 + eps) x - radius * s(x / radius, eps_s))``

    ``V_m,ij`` is ``barrier(|p_i - p_j|, 2 r_s, r_a + r_s, k2, eps_m, eps_s)`` and ``V_t,i``
    is ``barrier(d_t,i, r'_s, r_a, k3, eps_t, eps_s)``. The denominator is positive for
    every ``x > 0`` (NOTES item 4); x is clamped to ``MIN_DISTANCE`` first.

    Args:
        x: Distance [m].
        radius: Inner knot and scale: ``2 r_s`` or ``r'_s`` [m].
        outer: Outer knot where the barrier vanishes: ``r_a + r_s`` or ``r_a`` [m].
        gain: ``k2`` or ``k3``.
        eps: ``eps_m`` or ``eps_t``.
        eps_s: Arc size of ``s``.

    Returns:
        ``(V, dV/dx)``.
    """
    x = np.maximum(np.asarray(x, dtype=float), MIN_DISTANCE)
    sig, dsig = sigma(x, radius, outer)
    sat, dsat = smooth_saturation(x / radius, eps_s)
    den = (1.0 + eps) * x - radius * sat
    dden = (1.0 + eps) - dsat
    return gain * sig / den, gain * (dsig * den - sig * dden) / (den * den)


def avoidance_gain(distance, safety_radius: float, avoidance_radius: float, k2: float,
                   eps_m: float, eps_s: float):
    """``b_ij = -dV_m,ij/d|p~_m,ij| / |p~_m,ij|`` (below eq. controller1) [1/s].

    Non-negative; zero from ``r_a + r_s`` on.
    """
    r = np.maximum(np.asarray(distance, dtype=float), MIN_DISTANCE)
    _, dv = barrier(r, 2.0 * safety_radius, avoidance_radius + safety_radius, k2, eps_m, eps_s)
    return -dv / r


def panel_potential_gradient(points, a, b, d: float):
    """Gradient of the single-panel potential eq. (PanelPF), in closed form.

    ``phi(p, a, b, d) = integral over the segment [a, b] of ln(|p - x| - d) dx``. Its
    gradient points away from the panel. With ``t`` the coordinate along the panel relative
    to the foot of p, ``h`` the distance of p from the panel's line and
    ``c = sqrt(h^2 - d^2)``:

    * along the panel: ``ln(|p - a| - d) - ln(|p - b| - d)``;
    * away from it: ``(h / c) [atan(t d / (c rho)) + atan(t / c)]`` from ``t = -x_0`` to
      ``t = L - x_0``, ``rho = sqrt(h^2 + t^2)``.

    Points within d of the panel are outside phi's domain; their distances are clamped
    to ``MIN_DISTANCE`` above d so that the result stays finite and repulsive.

    Args:
        points: ``(M, 2)`` [m].
        a, b: Panel end points ``(2,)`` or ``(M, 2)`` [m].
        d: Threshold distance [m].

    Returns:
        ``(M, 2)``.
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ab = b - a
    length = np.sqrt((ab * ab).sum(axis=-1))
    e = ab / length[..., None]
    ap = p - a
    x0 = (ap * e).sum(axis=-1)
    normal = ap - x0[..., None] * e
    h = np.sqrt((normal * normal).sum(axis=-1))
    n_hat = np.where(h[..., None] > 0, normal / np.maximum(h, MIN_DISTANCE)[..., None], 0.0)
    h = np.maximum(h, d + MIN_DISTANCE)
    c = np.sqrt(np.maximum(h * h - d * d, MIN_DISTANCE * MIN_DISTANCE))

    def primitive(t):
        rho = np.sqrt(h * h + t * t)
        return np.arctan(t * d / (c * rho)) + np.arctan(t / c)

    along_n = (h / c) * (primitive(length - x0) - primitive(-x0))
    rho_a = np.maximum(np.sqrt((ap * ap).sum(axis=-1)) - d, MIN_DISTANCE)
    bp = p - b
    rho_b = np.maximum(np.sqrt((bp * bp).sum(axis=-1)) - d, MIN_DISTANCE)
    along_e = np.log(rho_a) - np.log(rho_b)
    return along_e[..., None] * e + along_n[..., None] * n_hat
