"""The loop model both simulators share, against hand computations: the vehicle's lag, the
motion capture's latency by sample, noise, dropout and stamps; the batch simulator's hold
and its determinism."""

import math
from dataclasses import replace

import numpy as np
import pytest
from judge import read_commands
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from vtube_agent.vehicle_model import lag_step
from vtube_analysis.bag import read_trajectories
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.settings import LoopSettings
from vtube_sim.batch import simulate
from vtube_sim.mocap import MocapModel, make_mocap
from vtube_sim.vehicle import FirstOrderLag, SecondOrderLag, VehicleState, make_vehicle


@pytest.mark.parametrize("steps", [1, 7, 1000])
def test_lag_step_response_is_exact_for_any_step(steps):
    """From rest, a held 1 m/s command through a lag T: v = 1 - exp(-t/T) and
    x = t - T (1 - exp(-t/T)), however the interval is cut."""
    vehicle, t_end, lag = FirstOrderLag(0.25), 0.6, 0.25
    state = VehicleState.at_rest([[0.0, 0.0]])
    for _ in range(steps):
        state = vehicle.step(state, np.array([[1.0, 0.0]]), t_end / steps)
    decay = math.exp(-t_end / lag)
    np.testing.assert_allclose(state.velocity, [[1.0 - decay, 0.0]], rtol=1e-12)
    np.testing.assert_allclose(state.position, [[t_end - lag * (1.0 - decay), 0.0]],
                               rtol=1e-12)


def test_no_lag_is_forward_euler_bit_for_bit():
    p, u = np.array([[0.3, -1.2], [4.0, 2.0]]), np.array([[1.5, 0.25], [-0.5, 3.0]])
    state = make_vehicle(LoopSettings()).step(VehicleState(p, np.zeros_like(p)), u, 0.001)
    assert np.array_equal(state.position, p + 0.001 * u)
    assert np.array_equal(state.velocity, u)


@pytest.mark.parametrize("lag", [0.0, 0.1, 0.25])
def test_the_agents_lag_step_matches_the_worlds_first_order_vehicle(lag):
    """The agents' model of their vehicle (vtube_agent.vehicle_model.lag_step) and the world's
    vehicle (vtube_sim.vehicle) are separate code: over random commands and steps they
    give the same trajectory to 1e-12."""
    rng = np.random.default_rng(7)
    world = FirstOrderLag(lag)
    state = VehicleState.at_rest([[0.0, 0.0], [1.0, -2.0]])
    p, v = state.position.copy(), state.velocity.copy()
    for _ in range(500):
        u, dt = rng.uniform(-2.0, 2.0, (2, 2)), float(rng.uniform(1e-4, 0.05))
        state = world.step(state, u, dt)
        p, v = lag_step(p, v, u, dt, lag)
        np.testing.assert_allclose(state.position, p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(state.velocity, v, rtol=0, atol=1e-12)


@pytest.mark.parametrize("zeta", [0.4, 0.7, 1.0, 1.5])
@pytest.mark.parametrize("steps", [1, 9, 600])
def test_second_order_step_response_is_the_textbook_one(zeta, steps):
    """From rest, a held 1 m/s command: the velocity of a damped second-order loop with
    w = 1 / T, however the interval is cut; position is its integral."""
    from scipy.integrate import quad

    lag, t_end = 0.2, 0.9
    w = 1.0 / lag
    vehicle = SecondOrderLag(lag, zeta)

    def v(t):
        if zeta < 1.0:
            wd = w * math.sqrt(1.0 - zeta * zeta)
            return 1.0 - math.exp(-zeta * w * t) * (math.cos(wd * t) + zeta * w / wd
                                                     * math.sin(wd * t))
        if zeta == 1.0:
            return 1.0 - math.exp(-w * t) * (1.0 + w * t)
        r1 = -w * (zeta - math.sqrt(zeta * zeta - 1.0))
        r2 = -w * (zeta + math.sqrt(zeta * zeta - 1.0))
        return 1.0 + (r2 * math.exp(r1 * t) - r1 * math.exp(r2 * t)) / (r1 - r2)

    state = VehicleState.at_rest([[0.0, 0.0]])
    for _ in range(steps):
        state = vehicle.step(state, np.array([[1.0, 0.0]]), t_end / steps)
    np.testing.assert_allclose(state.velocity[0, 0], v(t_end), rtol=1e-10)
    np.testing.assert_allclose(state.position[0, 0], quad(v, 0.0, t_end, epsabs=1e-13)[0],
                               rtol=1e-9)
    assert state.velocity[0, 1] == 0.0 and state.position[0, 1] == 0.0
    # It starts by accelerating from zero (no jump), unlike a first-order lag.
    first = vehicle.step(VehicleState.at_rest([[0.0, 0.0]]), np.array([[1.0, 0.0]]), 1e-3)
    assert 0.0 < first.velocity[0, 0] < 1e-3 * 1.0 / lag


def test_the_loop_chooses_the_vehicle():
    second = make_vehicle(LoopSettings(vehicle="second_order", response_time=0.1, damping=0.5))
    assert isinstance(second, SecondOrderLag) and second.damping == 0.5
    assert isinstance(make_vehicle(LoopSettings(response_time=0.1)), FirstOrderLag)
    with pytest.raises(ValueError, match="second_order vehicle needs one > 0"):
        make_vehicle(LoopSettings(vehicle="second_order"))
    with pytest.raises(ValueError, match=r"sim.vehicle: must be one of \('first_order', "
                                         r"'second_order'\), got 'third_order'"):
        make_vehicle(LoopSettings(vehicle="third_order"))


def test_lag_step_is_the_agents_model_too():
    pos, vel = lag_step(np.zeros(2), np.array([2.0, 0.0]), np.array([0.0, 1.0]), 0.1, 0.2)
    decay = math.exp(-0.5)
    np.testing.assert_allclose(vel, [2.0 * decay, 1.0 - decay])
    np.testing.assert_allclose(pos, [0.2 * 2.0 * (1 - decay), 0.1 - 0.2 * (1 - decay)])


def test_frames_arrive_after_the_latency_sample_by_sample():
    mocap = MocapModel(latency=0.03)
    rate, got = 100.0, []
    for k in range(50):
        t = k / rate
        mocap.capture(t, np.array([[t, 0.0]]))
        got += [(t, f.capture) for f in mocap.deliver(t)]
    # Frame k (captured at k/100) is handed out at the first capture time >= k/100 + 0.03.
    assert [c for _, c in got] == pytest.approx([k / rate for k in range(47)])
    for t, capture in got:
        assert t - capture == pytest.approx(0.03, abs=1e-9)
    assert len(mocap.pending) == 3


def test_noise_statistics_and_dropout_rate():
    mocap = MocapModel(noise_std=0.005, dropout=0.1, seed=3)
    truth = np.zeros((20, 2))
    frames = [mocap.capture(k * 0.01, truth) for k in range(5000)]
    noise = np.concatenate([f.positions for f in frames])
    assert abs(noise.mean()) < 1e-4
    assert noise.std() == pytest.approx(0.005, rel=0.02)
    seen = np.concatenate([f.visible for f in frames])
    assert (~seen).mean() == pytest.approx(0.1, abs=0.005)


def test_stamps_hide_the_stamp_delay():
    mocap = make_mocap(LoopSettings(latency=0.05, stamp_delay=0.03))
    frame = mocap.capture(1.0, np.zeros((1, 2)))
    assert (frame.capture, frame.stamp, frame.arrival) == pytest.approx((1.0, 1.03, 1.05))
    with pytest.raises(ValueError, match="sim.stamp_delay: 0.06 s must not exceed the latency"):
        LoopSettings(latency=0.05, stamp_delay=0.06)
    with pytest.raises(ValueError, match="sim.dropout: out of range"):
        MocapModel(dropout=1.0)


LAB = load_scenario("config/paper_lab.yaml")
PAPER = load_scenario("config/paper_sim.yaml")


def _lab(out, **loop):
    return simulate(LAB, out, progress=False, loop=replace(LAB.sim, **loop))


def test_the_command_is_held_between_control_ticks(tmp_path):
    """At 10 Hz, every recorded command changes only at its agent's ticks: consecutive
    changes are a whole number of periods apart (up to the 100 Hz recording). The paper's
    start, where every agent's command changes as the crowd spreads out."""
    simulate(PAPER, tmp_path, progress=False, loop=replace(
        PAPER.sim, control_rate=10.0, mocap_rate=100.0, response_time=0.2, duration=5.0))
    with AnyReader([tmp_path / "bag"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for name in PAPER.names:
            conns = [c for c in r.connections if c.topic == f"/{name}/cmd_vel"]
            stamps, cmds = [], []
            for conn, t, raw in r.messages(connections=conns):
                msg = r.deserialize(raw, conn.msgtype)
                stamps.append(t * 1e-9)
                cmds.append((msg.linear.x, msg.linear.y))
            change = np.flatnonzero(np.any(np.diff(cmds, axis=0) != 0, axis=1)) + 1
            gaps = np.diff(np.array(stamps)[change])
            assert len(gaps) > 10, name
            periods = gaps / 0.1
            assert np.all(np.abs(periods - np.round(periods)) < 0.11), name
            assert np.all(np.round(periods) >= 1), name


def test_a_real_loop_is_the_same_for_the_same_seed(tmp_path):
    loop = dict(control_rate=50.0, mocap_rate=120.0, latency=0.03, noise_std=0.005,
                dropout=0.1, response_time=0.1, start_spread=0.5, duration=4.0)
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        _lab(tmp_path / name, seed=seed, **loop)
    a, b, c = (read_trajectories(tmp_path / n / "bag") for n in "abc")
    assert all(np.array_equal(a.positions[n], b.positions[n]) for n in LAB.names)
    assert not all(np.array_equal(a.positions[n], c.positions[n]) for n in LAB.names)


def _first_command(bag, name):
    """(time since the bag's start [s], command) of the first non-zero ``/name/cmd_vel``
    in a batch bag."""
    times, commands = read_commands(bag, [name])[name]
    moving = np.flatnonzero(np.any(commands != 0.0, axis=1))
    assert len(moving), f"{name} never moved"
    return times[moving[0]], tuple(commands[moving[0]])


def test_the_vehicles_act_on_a_command_after_the_command_latency(tmp_path):
    """sim.command_latency: the batch's vehicles act on each step's command that long after
    the step. The agents (one process, one control phase) take their first step on the
    same start either way, so they compute the same first commands; the vehicles act on
    them 0.15 s later (to the 100 Hz record)."""
    loop = dict(control_rate=10.0, mocap_rate=100.0, duration=1.5,
                agents_per_process=LAB.n_agents)
    _lab(tmp_path / "now", **loop)
    _lab(tmp_path / "late", command_latency=0.15, **loop)
    for name in LAB.names:
        (t_now, u_now), (t_late, u_late) = (_first_command(tmp_path / k / "bag", name)
                                            for k in ("now", "late"))
        assert u_late == u_now, name
        assert t_late - t_now == pytest.approx(0.15, abs=0.011), name
