"""The whole flight: the tube's law up to the finishing line, then parking (pure maths, no
ROS).

Room: layer 1. One composition that the batch simulator (every agent in one call) and the
agent node (``AgentCore``, one row) both use, so the two fly the same thing:

* before the finishing line, the tube's law (``vtube_agent.laws``), which keeps agents off
  the legs and the start section;
* after it, per ``on_arrival``: ``fly_on`` (the paper's Assumption 2 on paper: fly on along
  ``t_c,N`` and leave everyone's avoidance), or ``park`` / ``land``: the parking law of
  ``vtube_agent.parking`` towards a slot of the exit area, from ``r_s`` before the line
  on (``Parking.parkers``: the tube's law cannot steer round a parker in its lane);
  every agent that parks stays everyone's neighbour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vtube_agent.laws import Law
from vtube_agent.parking import Parking
from vtube_msgs_py.exit_area import FLY_ON, LAND, PARK, ExitArea, resolve_on_arrival


@dataclass(frozen=True)
class FlightCommands:
    """Commands of the commanded rows.

    Attributes:
        velocity: ``(rows, 2)`` [m/s].
        quadrangle: ``(rows,)`` 1..N, N+1 once arrived.
        arrived: ``(rows,)`` bool.
        slot: ``(rows,)`` the parking slot's index in fill order, -1 if not parking.
    """

    velocity: np.ndarray
    quadrangle: np.ndarray
    arrived: np.ndarray
    slot: np.ndarray


class Flight:
    """A law, an optional exit area and what agents do after the finishing line.

    Args:
        law: The tube's law.
        exit_area: The exit area, or None.
        on_arrival: ``auto``, ``park``, ``land`` or ``fly_on`` (see
            :func:`~vtube_msgs_py.exit_area.resolve_on_arrival`).

    Raises:
        ValueError: ``park`` or ``land`` without an exit area.
    """

    def __init__(self, law: Law, exit_area: ExitArea | None, on_arrival: str = "auto"):
        self.law = law
        self.exit_area = exit_area
        self.on_arrival = resolve_on_arrival(on_arrival, exit_area is not None)
        self.parks = self.on_arrival in (PARK, LAND)
        self.parking = Parking.for_law(law, exit_area) \
            if self.parks and exit_area is not None else None

    @property
    def tube(self):
        return self.law.tube

    def commands(self, positions, max_speeds, rows: int | None = None, arrived=None,
                 velocities=None, dt: float | None = None,
                 candidates=None, bias=None) -> FlightCommands:
        """Commands of rows ``0..rows-1`` (see :meth:`vtube_agent.laws.Law.commands`);
        ``arrived`` marks agents known to have arrived (sticky), ``(M,)``. With
        ``candidates`` (laws with ``neighbour_lists`` only) each row sees only its own
        neighbours, and takes its parking slot from that view: a host's agents in one call
        get what each would get alone."""
        pos = np.ascontiguousarray(positions, dtype=float).reshape(-1, 2)
        rows = pos.shape[0] if rows is None else rows
        extra = {} if candidates is None else {"candidates": candidates}
        if bias is not None:
            extra["bias"] = bias
        out = self.law.commands(pos, max_speeds, rows=rows, arrived=arrived,
                                velocities=velocities, dt=dt, keep_arrived=self.parks,
                                **extra)
        slot = np.full(rows, -1, np.int64)
        velocity = out.velocity
        if self.parking is not None:
            parking = self.parking.parkers(pos)
            if arrived is not None:
                parking |= np.asarray(arrived, dtype=bool)
            parking[:rows] |= out.arrived
            if parking.any():
                park, slot = self.parking.commands(pos, max_speeds, parking, rows,
                                                   candidates)
                velocity = np.where((slot >= 0)[:, None], park, velocity)
        return FlightCommands(velocity, out.quadrangle, out.arrived, slot)


__all__ = ["FLY_ON", "LAND", "PARK", "Flight", "FlightCommands"]
