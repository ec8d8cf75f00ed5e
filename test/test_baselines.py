"""The CBF-QP and ORCA baselines, and the benchmark's metrics code."""

from dataclasses import replace

import numpy as np
import pytest

from vtube_analysis.metrics import centreline_remaining, passing_efficiency
from vtube_baselines._solvers import CbfQp, Orca, nominal_velocities
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.tube import Tube
from vtube_sim.batch import simulate
from vtube_sim.bench import growth_exponent

WIDE = Tube([[-10, 5], [10, 5]], [[-10, -5], [10, -5]])
R_S = 0.3


def _head_on(step, steps=800, dt=0.01):
    """Two agents flying at each other (a slight offset breaks the symmetry); each wants
    1 m/s towards the other's start. Returns the trajectory (T, 2, 2)."""
    p = np.array([[-3.0, 0.05], [3.0, -0.05]])
    goal_dir = np.array([[1.0, 0.0], [-1.0, 0.0]])
    v = np.zeros_like(p)
    out = [p]
    for _ in range(steps):
        v = step(p, goal_dir, v)
        p = p + dt * v
        out.append(p)
    return np.array(out)


def test_cbf_head_on_is_safe_and_both_get_past():
    cbf = CbfQp(WIDE, R_S, sensing_radius=2.0)
    traj = _head_on(lambda p, nom, v: cbf.filter(p, nom, np.ones(2), np.ones(2, bool))[0])
    gap = np.linalg.norm(traj[:, 0] - traj[:, 1], axis=1)
    assert gap.min() > 2 * R_S
    assert traj[-1, 0, 0] > 2.0 and traj[-1, 1, 0] < -2.0, "they swapped sides"
    assert cbf.infeasible == 0


def test_orca_head_on_is_safe_and_both_get_past():
    orca = Orca(WIDE, R_S, np.ones(2), 0.01, neighbour_dist=2.0)
    traj = _head_on(lambda p, nom, v: orca.filter(p, v, nom, np.ones(2, bool)))
    gap = np.linalg.norm(traj[:, 0] - traj[:, 1], axis=1)
    assert gap.min() > 2 * R_S
    assert traj[-1, 0, 0] > 2.0 and traj[-1, 1, 0] < -2.0


def test_cbf_respects_speed_limit_and_a_wall():
    cbf = CbfQp(WIDE, R_S, sensing_radius=2.0)
    p = np.array([[0.0, 5.0 - R_S - 0.05]])  # 5 cm from touching the left leg
    v, failed = cbf.filter(p, np.array([[0.0, 2.0]]), np.array([2.0]), np.ones(1, bool))
    assert not failed[0] and np.linalg.norm(v[0]) <= 2.0 + 1e-9
    # h = (r_s + 0.05)^2 - r_s^2; the constraint caps the speed towards the wall.
    h = (R_S + 0.05) ** 2 - R_S ** 2
    assert v[0, 1] <= 100.0 * h ** 3 / (2 * (R_S + 0.05)) + 1e-9


def test_nominal_velocity_follows_the_quadrangle():
    tube = load_scenario("config/paper_sim.yaml").tube
    p = np.array([[0.0, 2.0], [20.0, 0.0], [40.0, 2.0]])
    v = nominal_velocities(tube, p, np.array([1.0, 2.0, 3.0]), np.array([False, False, True]))
    np.testing.assert_allclose(v, [tube.forward_normals[1], 2 * tube.forward_normals[3],
                                   3 * tube.forward_normals[4]])


@pytest.mark.parametrize("controller", ["cbf", "orca"])
@pytest.mark.slow
def test_baselines_pass_the_lab_scenario_safely(tmp_path, controller):
    lab = load_scenario("config/paper_lab.yaml")
    s = simulate(lab, tmp_path, law=controller, progress=False)
    assert s["all_passed"] and s["controller"] == controller
    assert s["min_pair_distance"] > 2 * lab.safety_radius
    assert s["min_boundary_distance"] > lab.safety_radius
    if controller == "cbf":
        assert s["infeasible_qp_steps"] == 0


@pytest.mark.parametrize("controller", ["cbf", "orca"])
def test_baselines_fly_the_real_loop(tmp_path, controller):
    """Each agent an AgentCore (one agent at a time for laws without neighbour lists; ORCA
    gets the tracker's velocity estimates and the control period as its step)."""
    lab = load_scenario("config/paper_lab.yaml")
    s = simulate(lab, tmp_path, law=controller, progress=False,
                 loop=replace(lab.sim, control_rate=50.0, mocap_rate=120.0, latency=0.02))
    assert s["all_passed"] and s["pair_violation_samples"] == 0
    assert s["boundary_violation_samples"] == 0


def test_passing_efficiency_by_hand():
    tube = Tube([[0, 2], [5, 2], [10, 2]], [[0, -2], [5, -2], [10, -2]])
    assert centreline_remaining(tube, np.array([2.0, 0.7])) == pytest.approx(8.0)
    assert centreline_remaining(tube, np.array([7.5, -1.0])) == pytest.approx(2.5)
    starts = np.array([[2.0, 0.0], [0.0, 1.0], [4.0, 0.0]])
    speeds = np.array([2.0, 1.0, 1.0])
    # Agent 0: 8 m at 2 m/s = 4 s free flight, took 5 s; agent 1: 10 s, took 10 s.
    eff = passing_efficiency(tube, starts, speeds, np.array([5.0, 10.0, np.nan]))
    np.testing.assert_allclose(eff[:2], [0.8, 1.0])
    assert np.isnan(eff[2])


def test_growth_exponent_of_a_power_law():
    rows = [{"agents": m, "time_per_step": 3e-6 * m ** 1.2} for m in (20, 100, 500, 2000)]
    assert growth_exponent(rows) == pytest.approx(1.2)


def test_a_jittered_start_is_the_same_on_every_call_and_moves_no_agent_further():
    from vtube_sim.bench import jittered_start

    scenario = load_scenario("config/crowd.yaml")
    assert jittered_start(scenario, 0, 0.01) is scenario
    one, again, two = (jittered_start(scenario, k, 0.01) for k in (1, 1, 2))
    assert np.array_equal(one.positions, again.positions)
    assert not np.array_equal(one.positions, two.positions)
    for moved in (one, two):
        step = np.abs(moved.positions - scenario.positions)
        assert step.max() <= 0.01 and step.min() > 0.0
        assert moved.tube is scenario.tube and moved.names == scenario.names
