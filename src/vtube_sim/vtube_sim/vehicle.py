"""Vehicle models behind one interface, as crazyswarm2's ``crazyflie_sim`` backends:
``step(state, command, dt) -> state`` (pure numpy, no ROS).

Room: layer 1 simulation models, shared by the batch simulator and the sim node. A new
vehicle model is a new :class:`Vehicle` subclass registered in :data:`VEHICLES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from vtube_agent.estimation import lag_step


@dataclass(frozen=True)
class VehicleState:
    """Every vehicle's state.

    Attributes:
        position: ``(M, 2)`` [m], tube frame.
        velocity: ``(M, 2)`` [m/s].
    """

    position: np.ndarray
    velocity: np.ndarray

    @classmethod
    def at_rest(cls, positions) -> VehicleState:
        p = np.array(positions, dtype=float).reshape(-1, 2)
        return cls(p, np.zeros_like(p))


class Vehicle:
    """A vehicle model: integrates every vehicle over ``dt`` with its command held."""

    name: ClassVar[str] = ""

    def step(self, state: VehicleState, command: np.ndarray, dt: float) -> VehicleState:
        """The state after ``dt`` [s] with ``command`` ``(M, 2)`` [m/s] held."""
        raise NotImplementedError


class FirstOrderLag(Vehicle):
    """Each velocity follows its command as a first-order lag with time constant
    ``response_time`` [s]; with 0 it is the paper's single integrator (eq.
    SingleIntegral), ``p' = v = u``, integrated by forward Euler exactly as before."""

    name = "first_order_lag"

    def __init__(self, response_time: float = 0.0):
        if not (np.isfinite(response_time) and response_time >= 0):
            raise ValueError(f"sim.response_time: must be finite and >= 0, got "
                             f"{response_time!r}")
        self.response_time = float(response_time)

    def step(self, state, command, dt):
        position, velocity = lag_step(state.position, state.velocity, command, dt,
                                      self.response_time)
        return VehicleState(position, velocity)


#: Every vehicle model, by name.
VEHICLES = {FirstOrderLag.name: FirstOrderLag}


def make_vehicle(loop) -> Vehicle:
    """The vehicle model of a scenario's ``sim`` settings."""
    return FirstOrderLag(loop.response_time)
