"""Smooth functions and barrier functions of the paper (pure maths, no ROS).

Room: layer 1, pure maths. Each function takes and returns plain floats and is compiled
with numba (``cache=True``) so that the controller kernel can call it; it is callable from
Python as well. Every function is finite for every finite input (docs/paper-notes.md,
items 4 and 5).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_SQRT2 = math.sqrt(2.0)

#: Distances are clamped to at least this before dividing by them [m]
#: (docs/paper-notes.md, item 5).
MIN_DISTANCE = 1e-9


@njit(cache=True)
def sigma(x: float, d1: float, d2: float) -> tuple[float, float]:
    """Eq. (zerofunction): 1 for ``x <= d1``, 0 for ``x >= d2``, a cubic in between.

    The paper's cubic ``A x^3 + B x^2 + C x + D`` is the cubic Hermite step with zero slope
    at both knots; it is evaluated here as ``(1 - y)^2 (1 + 2 y)``, ``y = (x - d1)/(d2 - d1)``
    (``d1 < d2`` is checked where the knots are chosen).

    Returns:
        ``(sigma, dsigma/dx)``.
    """
    y = (x - d1) / (d2 - d1)
    if y <= 0.0:
        return 1.0, 0.0
    if y >= 1.0:
        return 0.0, 0.0
    return (1.0 - y) * (1.0 - y) * (1.0 + 2.0 * y), -6.0 * y * (1.0 - y) / (d2 - d1)


def sigma_paper(x: float, d1: float, d2: float) -> float:
    """Eq. (zerofunction) with the paper's coefficients A, B, C, D (a reference for tests)."""
    den = (d1 - d2) ** 3
    a, b = -2.0 / den, 3.0 * (d1 + d2) / den
    c, d = -6.0 * d1 * d2 / den, d2 * d2 * (3.0 * d1 - d2) / den
    if x <= d1:
        return 1.0
    if x >= d2:
        return 0.0
    return ((a * x + b) * x + c) * x + d


@njit(cache=True)
def smooth_saturation(x: float, eps_s: float) -> tuple[float, float]:
    """Eq. (sat): ``s(x, eps_s)`` equals x up to ``x_1``, 1 from ``x_2``, a circular arc in
    between; ``x_2 = 1 + eps_s / tan(67.5 deg)``, ``x_1 = x_2 - sin(45 deg) eps_s``.

    Returns:
        ``(s, ds/dx)``.
    """
    x2 = 1.0 + (_SQRT2 - 1.0) * eps_s  # 1 / tan(67.5 deg) = sqrt(2) - 1
    x1 = x2 - eps_s / _SQRT2
    if x <= x1:
        return x, 1.0
    if x >= x2:
        return 1.0, 0.0
    dz = x - x2
    root = math.sqrt(eps_s * eps_s - dz * dz)  # >= eps_s / sqrt(2) on [x1, x2]
    return 1.0 - eps_s + root, -dz / root


@njit(cache=True)
def barrier(x: float, radius: float, outer: float, gain: float, eps: float,
            eps_s: float) -> tuple[float, float]:
    """The barrier of eqs. (Vmij) and (Vti) and its derivative in x.

    ``V(x) = gain * sigma(x, radius, outer) / ((1 + eps) x - radius * s(x / radius, eps_s))``

    ``V_m,ij = barrier(|p_i - p_j|, 2 r_s, r_a + r_s, k2, eps_m, eps_s)`` and
    ``V_t,i = barrier(d_t,i, r'_s, r_a, k3, eps_t, eps_s)``. The denominator is positive for
    every ``x > 0`` (docs/paper-notes.md, item 4); x is clamped to ``MIN_DISTANCE`` first (item 5).

    Args:
        x: Distance [m].
        radius: Inner knot and scale, ``2 r_s`` or ``r'_s`` [m].
        outer: Outer knot where the barrier vanishes, ``r_a + r_s`` or ``r_a`` [m].
        gain: ``k2`` or ``k3``.
        eps: ``eps_m`` or ``eps_t``.
        eps_s: Arc size of ``s``.

    Returns:
        ``(V, dV/dx)``.
    """
    x = max(x, MIN_DISTANCE)
    sig, dsig = sigma(x, radius, outer)
    if sig == 0.0:
        return 0.0, 0.0
    sat, dsat = smooth_saturation(x / radius, eps_s)
    den = (1.0 + eps) * x - radius * sat
    dden = (1.0 + eps) - dsat
    return gain * sig / den, gain * (dsig * den - sig * dden) / (den * den)


@njit(cache=True)
def avoidance_gain(distance: float, safety_radius: float, avoidance_radius: float, k2: float,
                   eps_m: float, eps_s: float) -> float:
    """``b_ij = -dV_m,ij/d|p~_m,ij| / |p~_m,ij|`` (below eq. controller1) [1/s].

    Non-negative; zero from ``r_a + r_s`` on.
    """
    r = max(distance, MIN_DISTANCE)
    _, dv = barrier(r, 2.0 * safety_radius, avoidance_radius + safety_radius, k2, eps_m, eps_s)
    return -dv / r


@njit(cache=True)
def _panel_primitive(t: float, h: float, c: float, d: float) -> float:
    """``integral of h / (rho (rho - d)) dt`` up to the factor ``h / c``, for h > d."""
    rho = math.sqrt(h * h + t * t)
    return math.atan(t * d / (c * rho)) + math.atan(t / c)


@njit(cache=True)
def _panel_primitive_beyond(t: float, h: float, k: float, d: float) -> float:
    """The same for h < d, ``k = sqrt(d^2 - h^2)``, on a stretch where ``|t| > k``
    (past an end of the panel): atan(z / (i k)) continues to -i atanh(z / k)."""
    rho = math.sqrt(h * h + t * t)
    y1, y2 = t * d / (k * rho), t / k
    return -0.5 * (math.log(abs((1.0 + y1) / (1.0 - y1))) + math.log(abs((1.0 + y2) / (1.0 - y2))))


@njit(cache=True)
def panel_potential_gradient(px: float, py: float, ax: float, ay: float, bx: float,
                             by: float, d: float) -> tuple[float, float]:
    """Gradient of the single-panel potential eq. (PanelPF), in closed form.

    ``phi(p, a, b, d)`` is the integral over the segment ``[a, b]`` of ``ln(|p - x| - d)``.
    Its gradient points away from the panel. With ``t`` the coordinate along the panel
    relative to the foot of p, ``h`` the distance of p from the panel's line and
    ``c = sqrt(h^2 - d^2)``:

    * along the panel (a to b): ``ln(|p - a| - d) - ln(|p - b| - d)``;
    * away from it: ``(h / c) [atan(t d / (c rho)) + atan(t / c)]`` taken from
      ``t = -x_0`` to ``t = L - x_0``, with ``rho = sqrt(h^2 + t^2)``.

    Past an end of the panel a point may be nearer than d to its line but farther than d
    from every panel point; there ``c`` is imaginary and the atan terms continue to atanh.
    Points within d of the panel are outside phi's domain; their distances are clamped to
    ``MIN_DISTANCE`` above d so that the result stays finite and repulsive.

    Returns:
        ``(dphi/dx, dphi/dy)``.
    """
    ex, ey = bx - ax, by - ay
    length = math.sqrt(ex * ex + ey * ey)
    ex, ey = ex / length, ey / length
    apx, apy = px - ax, py - ay
    x0 = apx * ex + apy * ey
    nx, ny = apx - x0 * ex, apy - x0 * ey
    h = math.sqrt(nx * nx + ny * ny)
    if h > 0.0:
        nx, ny = nx / h, ny / h
    dist_a = math.sqrt(apx * apx + apy * apy)
    dist_b = math.hypot(px - bx, py - by)
    beyond = x0 < 0.0 or x0 > length
    if h < MIN_DISTANCE and beyond and min(dist_a, dist_b) > d:
        along_n = 0.0  # on the panel's line past an end: no normal component
    elif h < d - MIN_DISTANCE and beyond and min(dist_a, dist_b) > d:
        k = math.sqrt(d * d - h * h)
        along_n = (h / k) * (_panel_primitive_beyond(length - x0, h, k, d)
                             - _panel_primitive_beyond(-x0, h, k, d))
    else:
        h = max(h, d + MIN_DISTANCE)
        c = math.sqrt(max(h * h - d * d, MIN_DISTANCE * MIN_DISTANCE))
        along_n = (h / c) * (_panel_primitive(length - x0, h, c, d)
                             - _panel_primitive(-x0, h, c, d))
    rho_a = max(dist_a - d, MIN_DISTANCE)
    rho_b = max(dist_b - d, MIN_DISTANCE)
    along_e = math.log(rho_a) - math.log(rho_b)
    return along_e * ex + along_n * nx, along_e * ey + along_n * ny


@njit(cache=True)
def saturate(x: float, y: float, v_max: float) -> tuple[float, float]:
    """Eq. (sat) on a vector: ``(x, y)`` scaled down to length ``v_max`` if longer [m/s]."""
    norm = math.sqrt(x * x + y * y)
    if norm > v_max:
        return x * (v_max / norm), y * (v_max / norm)
    return x, y


@njit(cache=True)
def avoidance_sums(pos, pair_i, pair_j, rows, r_s, r_a, k2, eps_m, eps_s):
    """``sum_j b_ij (p_i - p_j)`` for rows ``0..rows-1``, over the pairs in the order given
    (so one agent's call and the swarm's agree bit for bit), ``(rows, 2)`` [m/s]."""
    out = np.zeros((rows, 2))
    for p in range(pair_i.shape[0]):
        i, j = pair_i[p], pair_j[p]
        if i >= rows:
            continue
        dx, dy = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1]
        b = avoidance_gain(math.sqrt(dx * dx + dy * dy), r_s, r_a, k2, eps_m, eps_s)
        out[i, 0] += b * dx
        out[i, 1] += b * dy
    return out
