"""The baselines as control laws: ``cbf`` (decentralised CBF-QP, Wang, Ames, Egerstedt
2017, in the Robotarium's form) and ``orca`` (RVO2 through pyrvo), registered through the
``vtube.laws`` entry point group.

Room: layer 1, comparison controllers. Both take the paper's line term ``v_m t_c`` as their
nominal input and make it safe their own way (``vtube_baselines._solvers``). An agent counts
as arrived when the caller says so (a simulator's sticky arrival), else by the tube's own
test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vtube_agent.laws import Commands, Law, as_points, as_speeds
from vtube_baselines._solvers import CbfQp, Orca, nominal_velocities
from vtube_msgs_py.settings import Settings, setting


@dataclass(frozen=True)
class CbfSettings(Settings):
    SECTION = "controller"

    gamma: float = setting(100.0, "barrier gain of h^3 (the Robotarium's default)",
                           "1/(m^4 s)", 0.0, 1e9, low_open=True)


@dataclass(frozen=True)
class OrcaSettings(Settings):
    SECTION = "controller"

    time_horizon: float = setting(2.0, "ORCA time horizon for agents", "s", 0.0, 100.0,
                                  low_open=True)
    time_horizon_obst: float = setting(1.0, "ORCA time horizon for the tube's legs", "s", 0.0,
                                       100.0, low_open=True)
    max_neighbours: int = setting(20, "most neighbours ORCA considers", "", 1, 1000)


def _arrival(law: Law, positions: np.ndarray, arrived) -> np.ndarray:
    if arrived is not None:
        return np.asarray(arrived, dtype=bool)
    return law.tube.locate(positions) > law.tube.n_quads


class CbfLaw(Law):
    """Decentralised CBF-QP: ``min |u - u_nom|^2`` under pair, leg and speed constraints."""

    name = "cbf"
    Settings = CbfSettings
    settings: CbfSettings

    def __init__(self, tube, safety_radius, avoidance_radius, settings=None):
        super().__init__(tube, safety_radius, avoidance_radius, settings or CbfSettings())
        self.qp = CbfQp(tube, self.safety_radius, self.avoidance_radius + self.safety_radius,
                        self.settings.gamma)
        self.stats = {"infeasible_qp_steps": 0}

    def commands(self, positions, max_speeds, rows=None, arrived=None, velocities=None,
                 dt=None, keep_arrived=False, candidates=None, bias=None) -> Commands:
        """See ``Law.commands``; ``candidates`` and ``bias`` are not taken (it finds its
        own neighbours, and takes no detour)."""
        pos = as_points("positions", positions)
        rows = pos.shape[0] if rows is None else rows
        vm = as_speeds(max_speeds, rows)
        done = _arrival(self, pos, arrived)
        nominal = nominal_velocities(self.tube, pos[:rows], vm, done[:rows])
        v, failed = self.qp.filter(pos, nominal, vm, ~done | keep_arrived, rows)
        self.stats["infeasible_qp_steps"] += int(failed.sum())
        q = self.tube.locate(pos[:rows])
        return Commands(v, np.where(done[:rows], self.tube.n_quads + 1, q), done[:rows])


class OrcaLaw(Law):
    """ORCA with agents of radius ``r_s`` and the legs as line obstacles. Needs the agents'
    current velocities and the time step; keeps its simulator between calls."""

    name = "orca"
    Settings = OrcaSettings
    settings: OrcaSettings

    def __init__(self, tube, safety_radius, avoidance_radius, settings=None):
        super().__init__(tube, safety_radius, avoidance_radius, settings or OrcaSettings())
        self._orca = None
        self._key = None

    def commands(self, positions, max_speeds, rows=None, arrived=None, velocities=None,
                 dt=None, keep_arrived=False, candidates=None, bias=None) -> Commands:
        """See ``Law.commands``; ``candidates`` and ``bias`` are not taken (it finds its
        own neighbours, and takes no detour)."""
        pos = as_points("positions", positions)
        m = pos.shape[0]
        rows = m if rows is None else rows
        vm = as_speeds(max_speeds, rows)
        if dt is None or not dt > 0:
            raise ValueError(f"orca: needs the time step dt > 0, got {dt!r}")
        # Neighbours that are not commanded get the largest commanded speed.
        speeds = np.concatenate([vm, np.full(m - rows, vm.max())])
        key = (m, float(dt), tuple(speeds))
        if key != self._key:
            s = self.settings
            self._orca = Orca(self.tube, self.safety_radius, speeds, dt,
                              self.avoidance_radius + self.safety_radius, s.time_horizon,
                              s.time_horizon_obst, s.max_neighbours)
            self._key = key
        vel = np.zeros((m, 2)) if velocities is None else np.asarray(velocities, dtype=float)
        done = _arrival(self, pos, arrived)
        nominal = nominal_velocities(self.tube, pos, speeds, done)
        v = self._orca.filter(pos, vel, nominal, ~done | keep_arrived)[:rows]
        q = self.tube.locate(pos[:rows])
        return Commands(v, np.where(done[:rows], self.tube.n_quads + 1, q), done[:rows])
