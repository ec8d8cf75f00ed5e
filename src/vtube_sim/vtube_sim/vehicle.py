"""The simulated world's vehicle models behind one interface, as crazyswarm2's
``crazyflie_sim`` backends: ``step(state, command, dt) -> state`` (pure numpy and scipy, no
ROS).

Room: layer 1 simulation models, the **world**: shared by the batch simulator and the sim
node, and written here from the physics, not borrowed from the agents. What an agent
believes about its vehicle is ``vtube_agent.vehicle_model`` (``lag_step``) and
``vtube_agent.own_model`` (``OwnModel``); the two are separate code, checked against each
other (``test/test_loop_model.py``), so a mistake in the agents' model shows as a mismatch
instead of being made twice.

* ``first_order``: the velocity follows the command as a first-order lag, ``dv/dt = (u - v)
  / T`` (``response_time`` T; 0: ``v = u``, the paper's single integrator).
* ``second_order``: a velocity loop with damping, ``d2v/dt2 = w^2 (u - v) - 2 zeta w dv/dt``
  with ``w = 1 / response_time`` and ``zeta`` = ``damping``: closer to a quadrotor, whose
  velocity answers a step by tilting first (no jump in acceleration), and overshoots
  below ``zeta = 1``.

Both are linear with the command held over a step, so each step is exact for any ``dt``:
the first order by its analytic solution, the second by the matrix exponential of the
system (``scipy.linalg.expm``, cached per ``dt``). A new model is a :class:`Vehicle` subclass in
:data:`VEHICLES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import ClassVar

import numpy as np
from scipy.linalg import expm


@dataclass(frozen=True)
class VehicleState:
    """Every vehicle's state.

    Attributes:
        position: ``(M, 2)`` [m], tube frame.
        velocity: ``(M, 2)`` [m/s].
        acceleration: ``(M, 2)`` [m/s^2] (second-order vehicles; zero otherwise).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray | None = field(default=None)

    @classmethod
    def at_rest(cls, positions) -> VehicleState:
        p = np.array(positions, dtype=float).reshape(-1, 2)
        return cls(p, np.zeros_like(p), np.zeros_like(p))


class Vehicle:
    """A vehicle model: integrates every vehicle over ``dt`` with its command held."""

    name: ClassVar[str] = ""

    @classmethod
    def of_loop(cls, loop) -> Vehicle:
        """The model with a scenario's ``sim`` settings (``LoopSettings``: its
        ``response_time`` and whatever else the model takes)."""
        raise NotImplementedError

    def step(self, state: VehicleState, command: np.ndarray, dt: float) -> VehicleState:
        """The state after ``dt`` [s] with ``command`` ``(M, 2)`` [m/s] held."""
        raise NotImplementedError


def _positive_or_zero(key: str, value: float) -> float:
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"sim.{key}: must be finite and >= 0, got {value!r}")
    return float(value)


@lru_cache(maxsize=64)
def _transition(system: tuple, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Gamma)`` of ``x' = A x + B u`` over ``dt`` with ``u`` held:
    ``x(dt) = Phi x(0) + Gamma u``, from the exponential of ``[[A, B], [0, 0]] dt``."""
    a = np.array(system[0])
    b = np.array(system[1]).reshape(-1, 1)
    n = a.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n:] = a, b
    e = expm(big * dt)
    return e[:n, :n], e[:n, n]


class FirstOrderLag(Vehicle):
    """``dv/dt = (u - v) / T``: with 0, ``p' = v = u`` (eq. SingleIntegral), integrated by
    forward Euler exactly as the paper's MATLAB does (bit for bit)."""

    name = "first_order"

    def __init__(self, response_time: float = 0.0):
        self.response_time = _positive_or_zero("response_time", response_time)

    @classmethod
    def of_loop(cls, loop) -> Vehicle:
        return cls(loop.response_time)

    def step(self, state, command, dt):
        u = np.asarray(command, dtype=float)
        if self.response_time == 0.0:
            return VehicleState(state.position + dt * u, u.copy(), np.zeros_like(u))
        # The analytic solution from v(0): v - u decays as exp(-t/T), and p integrates it.
        t = self.response_time
        decay = math.exp(-dt / t)
        error = state.velocity - u
        return VehicleState(state.position + dt * u + t * (1.0 - decay) * error,
                            u + decay * error, -decay * error / t)


class SecondOrderLag(Vehicle):
    """``v'' = w^2 (u - v) - 2 zeta w v'``, ``w = 1 / response_time``: a damped velocity
    loop (``damping`` zeta; 1 is critical, below it the velocity overshoots)."""

    name = "second_order"

    def __init__(self, response_time: float, damping: float = 0.7):
        self.response_time = _positive_or_zero("response_time", response_time)
        self.damping = _positive_or_zero("damping", damping)
        if self.response_time == 0.0:
            raise ValueError("sim.response_time: a second_order vehicle needs one > 0, got 0")

    @classmethod
    def of_loop(cls, loop) -> Vehicle:
        return cls(loop.response_time, loop.damping)

    def step(self, state, command, dt):
        u = np.asarray(command, dtype=float)
        w, z = 1.0 / self.response_time, self.damping
        # x = (p, v, a): p' = v, v' = a, a' = w^2 (u - v) - 2 z w a.
        phi, gamma = _transition((((0.0, 1.0, 0.0), (0.0, 0.0, 1.0),
                                   (0.0, -w * w, -2.0 * z * w)), (0.0, 0.0, w * w)), float(dt))
        acc = state.acceleration if state.acceleration is not None else np.zeros_like(u)
        x = (state.position, state.velocity, acc)
        new = [sum(phi[i, j] * x[j] for j in range(3)) + gamma[i] * u for i in range(3)]
        return VehicleState(*new)


#: Every vehicle model, by name: the one place a model is registered (``sim.vehicle``
#: names one; the settings do not list them).
VEHICLES: dict[str, type[Vehicle]] = {FirstOrderLag.name: FirstOrderLag,
                                      SecondOrderLag.name: SecondOrderLag}


def make_vehicle(loop) -> Vehicle:
    """The vehicle model of a scenario's ``sim`` settings (``vehicle``, ``response_time``,
    ``damping``).

    Raises:
        ValueError: an unknown ``sim.vehicle``, or settings the model refuses, naming the
            key and its value.
    """
    if loop.vehicle not in VEHICLES:
        raise ValueError(f"sim.vehicle: must be one of {tuple(VEHICLES)}, got {loop.vehicle!r}")
    return VEHICLES[loop.vehicle].of_loop(loop)
