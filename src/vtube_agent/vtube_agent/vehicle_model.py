"""The vehicle agents assume (pure maths, no ROS): a first-order velocity lag
``dv/dt = (u - v) / T`` integrated exactly over a held command (:func:`lag_xy`,
:func:`lag_step` on arrays; ``T = 0``: ``v = u``), and how far such a vehicle can fly off
its line (:func:`off_line`).

Room: layer 1, what the agents believe (with ``vtube_agent.own_model``, their own vehicle,
and ``vtube_agent.tracker``, their neighbours). The simulated world's vehicles are separate
code (``vtube_sim.vehicle``), checked against this (``test/test_loop_model.py``).

The **lead point** ``z = p + T v`` is what the controller steers. For the lag model
``dz/dt = v + T (u - v) / T = u``: the lead point is exactly a single integrator driven by
the command, the system the paper's guarantees are for. And the real position follows it
safely: along any direction ``e``, ``e.p`` has an extremum only where ``e.v = 0``, and there
``e.p = e.z``; so a leg that the lead point never comes within ``r_s`` of, the vehicle never
does either (the README gives the argument for pairs).

Times [s]; positions ``(.., 2)`` [m], tube frame.
"""

from __future__ import annotations

import math

import numpy as np

#: Estimation uncertainties are this many standard deviations.
UNCERTAINTY_SIGMAS = 3.0


def off_line(s, response_time: float):
    """How far a vehicle can depart from the line it flew, per m/s of change in its
    velocity, ``s`` [s] after the change began (``s`` a float or an array): the first-order
    lag's ``s - T (1 - exp(-s / T))`` [m per m/s]; ``T`` = ``response_time`` [s], 0: ``s``
    (the velocity changes at once). Quadratic for ``s`` well below ``T``, then linear."""
    if response_time <= 0.0:
        return s
    return s + response_time * np.expm1(-np.asarray(s) / response_time)


def lag_xy(px, py, vx, vy, ux, uy, dt: float, response_time: float):
    """Exact first-order lag over ``dt`` [s] with the command ``(ux, uy)`` held, component
    by component: the new ``(px, py, vx, vy)`` [m, m/s]. Plain arithmetic, so it takes
    floats (the own model, at every pose and step) or arrays alike. ``response_time`` ``T``
    [s]; 0: ``v = u``."""
    if response_time <= 0.0:
        return px + dt * ux, py + dt * uy, ux, uy
    decay = math.exp(-dt / response_time)
    k = response_time * (1.0 - decay)
    lx, ly = vx - ux, vy - uy
    return px + dt * ux + k * lx, py + dt * uy + k * ly, ux + decay * lx, uy + decay * ly


def lag_step(position, velocity, command, dt: float, response_time: float):
    """:func:`lag_xy` on ``(.., 2)`` arrays: returns the new ``(position, velocity)``
    [m, m/s]."""
    p, v, u = (np.asarray(a, dtype=float) for a in (position, velocity, command))
    px, py, vx, vy = lag_xy(p[..., 0], p[..., 1], v[..., 0], v[..., 1], u[..., 0],
                            u[..., 1], dt, response_time)
    return np.stack([px, py], axis=-1), np.stack([vx, vy], axis=-1)
