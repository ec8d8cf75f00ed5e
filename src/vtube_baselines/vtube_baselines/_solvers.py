"""The baselines' solvers: a decentralised CBF-QP safety filter and ORCA (pure maths and
solvers, no ROS).

Room: layer 1, comparison controllers; ``vtube_baselines.laws`` wraps them as laws. Both
take the nominal velocity the paper's line term gives (``v_m t_c`` of the agent's
quadrangle; after arrival ``v_m t_c,N`` and no constraints) and make it safe their own way:

* **CBF-QP**, after Wang, Ames, Egerstedt 2017, decentralised as the Robotarium's
  ``create_single_integrator_barrier_certificate``: each agent solves
  ``min |u - u_nom|^2`` subject to, per neighbour within ``sensing_radius``,
  ``-2 (p_i - p_j)^T u <= gamma h_ij^3 / 2`` with ``h_ij = |p_i - p_j|^2 - (2 r_s)^2`` (each
  agent takes half), per tube leg within range ``-2 (p - c)^T u <= gamma h^3`` with c the
  closest leg point and ``h = |p - c|^2 - r_s^2`` (inside the tube), and the speed limit as
  an inscribed regular polygon of linear constraints. Solved with ``quadprog``; an
  infeasible QP makes the agent stop and is counted.
* **ORCA** through ``pyrvo`` (RVO2): agents of radius r_s, tube legs as line obstacles,
  preferred velocity ``u_nom``. Positions are set from the simulator each step and ORCA's
  new velocity is the command, so the same integrator moves every controller's agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import quadprog

from vtube_msgs_py.tube import Tube

#: Sides of the polygon inscribed in the speed disc.
SPEED_POLYGON_SIDES = 16


def nominal_velocities(tube: Tube, positions: np.ndarray, max_speeds: np.ndarray,
                       arrived: np.ndarray) -> np.ndarray:
    """``v_m t_c,q`` of each agent's quadrangle q (``t_c,N`` after arrival) [m/s]."""
    q = np.minimum(tube.locate(positions), tube.n_quads)
    t = tube.forward_normals[np.where(arrived, tube.n_quads, q)]
    return max_speeds[:, None] * t


def _closest_on_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    lam = np.clip(((p - a) * ab).sum(axis=1) / (ab * ab).sum(axis=1), 0.0, 1.0)
    return a + lam[:, None] * ab


@dataclass
class CbfQp:
    """Decentralised CBF-QP safety filter.

    Attributes:
        tube: The tube.
        safety_radius: r_s [m].
        sensing_radius: Neighbours and legs closer than this are constrained [m].
        gamma: Barrier gain [1/(m^4 s)] (the Robotarium's default is 100 for its cubic).
    """

    tube: Tube
    safety_radius: float
    sensing_radius: float
    gamma: float = 100.0
    infeasible: int = 0

    def __post_init__(self):
        self.leg_a = self.tube.leg_segments[:, 0]
        self.leg_b = self.tube.leg_segments[:, 1]
        angles = 2 * np.pi * np.arange(SPEED_POLYGON_SIDES) / SPEED_POLYGON_SIDES
        self.speed_dirs = np.column_stack([np.cos(angles), np.sin(angles)])
        # Inscribed polygon: its faces are cos(pi/n) v_m from the centre.
        self.speed_face = np.cos(np.pi / SPEED_POLYGON_SIDES)

    def filter(self, positions: np.ndarray, nominal: np.ndarray, max_speeds: np.ndarray,
               active: np.ndarray, rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Safe commands ``(rows, 2)`` of agents ``0..rows-1`` (default all) and their
        infeasible mask; inactive agents keep their nominal velocity and constrain nobody.
        ``nominal`` and ``max_speeds`` cover the commanded rows."""
        rows = len(positions) if rows is None else rows
        out = nominal[:rows].copy()
        failed = np.zeros(rows, bool)
        r2 = (2.0 * self.safety_radius) ** 2
        idx = np.flatnonzero(active)
        inside = self.tube.contains(positions[:rows])
        for i in idx[idx < rows]:
            p = positions[i]
            normals: list = []
            bounds: list = []
            d = p - positions[idx]
            dist2 = (d * d).sum(axis=1)
            near = (dist2 < self.sensing_radius ** 2) & (idx != i)
            for dp, dd in zip(d[near], dist2[near], strict=True):
                normals.append(-2.0 * dp)
                bounds.append(0.5 * self.gamma * (dd - r2) ** 3)
            if inside[i]:
                c = _closest_on_segments(np.broadcast_to(p, self.leg_a.shape), self.leg_a,
                                         self.leg_b)
                dc = p - c
                dc2 = (dc * dc).sum(axis=1)
                for v, vv in zip(dc[dc2 < self.sensing_radius ** 2],
                                 dc2[dc2 < self.sensing_radius ** 2], strict=True):
                    normals.append(-2.0 * v)
                    bounds.append(self.gamma * (vv - self.safety_radius ** 2) ** 3)
            normals.extend(self.speed_dirs)
            bounds.extend(np.full(SPEED_POLYGON_SIDES, self.speed_face * max_speeds[i]))
            a = np.array(normals)
            b = np.array(bounds)
            try:
                # quadprog: min 1/2 x^T G x - a^T x  s.t.  C^T x >= b.
                out[i] = quadprog.solve_qp(np.eye(2), nominal[i].astype(float), -a.T, -b, 0)[0]
            except ValueError:
                out[i] = 0.0
                failed[i] = True
        self.infeasible += int(failed.sum())
        return out, failed


class Orca:
    """ORCA (RVO2 through pyrvo) with the tube's legs as line obstacles.

    Args:
        tube: The tube.
        safety_radius: Agent radius r_s [m].
        max_speeds: ``(M,)`` [m/s].
        dt: Time step [s].
        neighbour_dist: Neighbour search distance [m].
        time_horizon: ORCA time horizon for agents [s].
        time_horizon_obst: ORCA time horizon for obstacles [s].
    """

    def __init__(self, tube: Tube, safety_radius: float, max_speeds: np.ndarray, dt: float,
                 neighbour_dist: float, time_horizon: float = 2.0,
                 time_horizon_obst: float = 1.0, max_neighbours: int = 20):
        import pyrvo

        self.sim = pyrvo.RVOSimulator(dt, neighbour_dist, max_neighbours, time_horizon,
                                      time_horizon_obst, safety_radius, float(max_speeds.max()))
        for i, v in enumerate(max_speeds):
            self.sim.add_agent((0.0, 0.0))
            self.sim.set_agent_max_speed(i, float(v))
        for side in (tube.left, tube.right):
            for a, b in zip(side[:-1], side[1:], strict=True):
                self.sim.add_obstacle([tuple(map(float, a)), tuple(map(float, b))])
        self.sim.process_obstacles()
        self.far = np.column_stack([1e6 + 10.0 * np.arange(len(max_speeds)),
                                    np.full(len(max_speeds), 1e6)])

    def filter(self, positions: np.ndarray, velocities: np.ndarray, nominal: np.ndarray,
               active: np.ndarray) -> np.ndarray:
        """Commands ``(M, 2)``: ORCA's new velocity for active agents, nominal otherwise
        (inactive agents are parked far away, so nobody avoids them)."""
        out = nominal.copy()
        for i in range(len(positions)):
            where = positions[i] if active[i] else self.far[i]
            self.sim.set_agent_position(i, (float(where[0]), float(where[1])))
            self.sim.set_agent_velocity(i, (float(velocities[i, 0]), float(velocities[i, 1])))
            self.sim.set_agent_pref_velocity(i, (float(nominal[i, 0]), float(nominal[i, 1])))
        self.sim.do_step()
        for k in np.flatnonzero(active):
            out[k] = self.sim.get_agent_velocity(int(k)).to_tuple()
        return out
