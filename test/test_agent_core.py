"""The agent's failsafes and output conversion, without ROS."""

import math

import numpy as np
import pytest

from vtube_agent.agent_core import ERROR, OK, REJECT_MEMORY, WARN, AgentConfig, AgentCore
from vtube_agent.controller import ControllerParams, velocity_command
from vtube_msgs_py.tube import Tube

TUBE = Tube([[0, 2], [10, 2]], [[0, -2], [10, -2]])
PARAMS = ControllerParams(0.3, 0.6)


def core(**kw):
    c = AgentCore(AgentConfig("agent_0", 1.0, **kw), PARAMS)
    return c


def test_hovers_until_it_has_a_tube_and_a_pose():
    c = core()
    s = c.step(0.0)
    assert s.level == WARN and "no tube" in s.message and not s.velocity.any()
    c.set_tube(TUBE)
    s = c.step(0.0)
    assert s.level == WARN and "no own pose" in s.message and not s.velocity.any()
    c.on_own_pose([1.0, 0.0], 0.0, "world", 5.0, now=1.0)
    s = c.step(1.1)
    assert s.level == OK and s.pose_stamp == 5.0
    np.testing.assert_allclose(s.velocity, [1.0, 0.0], atol=1e-12)


def test_stale_own_pose_means_hover():
    c = core(pose_timeout=0.5)
    c.set_tube(TUBE)
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, now=10.0)
    assert c.step(10.4).velocity.any()
    s = c.step(10.6)
    assert not s.velocity.any() and s.level == WARN and "0.600 s old" in s.message


def test_stale_neighbours_are_dropped_and_self_is_excluded():
    c = core(neighbour_timeout=0.5)
    c.set_tube(TUBE)
    c.on_own_pose([5.0, 0.0], 0.0, "world", 0.0, now=0.0)
    # The array holds the agent itself (within r_s of its own pose) and one neighbour.
    c.on_pose_array([[5.01, 0.0], [5.0 + 0.7, 0.1]], "world", now=0.0)
    c.on_neighbour_pose("/other/pose", [4.4, 0.0], "world", now=0.3)
    near = c.neighbours(0.4)
    np.testing.assert_allclose(near, [[5.7, 0.1], [4.4, 0.0]])
    np.testing.assert_allclose(c.neighbours(0.6), [[4.4, 0.0]])
    assert c.neighbours(0.9).shape == (0, 2)
    c.on_own_pose([5.0, 0.0], 0.0, "world", 0.0, now=0.0)
    s = c.step(0.4)
    expected = velocity_command(TUBE, PARAMS, [5.0, 0.0], 1.0, [[5.7, 0.1], [4.4, 0.0]])
    np.testing.assert_array_equal(s.velocity, expected)
    assert s.neighbours == 2


def test_non_finite_and_foreign_frame_poses_are_ignored_and_reported():
    c = core()
    c.set_tube(TUBE)
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, now=0.0)
    c.on_own_pose([np.nan, 0.0], 0.0, "world", 0.0, now=0.1)
    c.on_own_pose([3.0, 0.0], 0.0, "map", 0.0, now=0.2)
    c.on_neighbour_pose("/x/pose", [np.inf, 0.0], "world", now=0.2)
    assert c.rejected == 3
    np.testing.assert_array_equal(c.own.position, [1.0, 0.0])
    s = c.step(0.3)
    assert s.level == WARN and s.velocity.any()
    assert "frame 'map' is not the tube frame 'world'" in s.message or "non-finite" in s.message
    c.on_pose_array([[2.0, 0.0], [np.nan, 1.0]], "world", now=0.3)
    assert len(c.array[0]) == 1 and c.rejected == 4
    # The warning fades REJECT_MEMORY after the last rejected input.
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, now=0.2 + REJECT_MEMORY)
    assert c.step(0.2 + REJECT_MEMORY).level == WARN
    assert c.step(0.4 + REJECT_MEMORY).level == OK


def test_outside_the_tube_hovers_with_an_error():
    c = core()
    c.set_tube(TUBE)
    c.on_own_pose([5.0, 2.5], 0.0, "world", 0.0, now=0.0)
    s = c.step(0.0)
    assert s.level == ERROR and not s.velocity.any() and "outside the tube" in s.message
    assert "0.500 m beyond" in s.message


def test_live_tube_update_changes_the_command():
    c = core()
    c.set_tube(TUBE)
    c.on_own_pose([3.0, 2.0], 0.0, "world", 0.0, now=0.0)
    before = c.step(0.0).velocity
    turned = Tube([[0, 2], [2, 6]], [[0, -2], [6, 4]])
    c.set_tube(turned)
    after = c.step(0.0).velocity
    np.testing.assert_array_equal(after, velocity_command(turned, PARAMS, [3.0, 2.0], 1.0, []))
    assert np.linalg.norm(after - before) > 0.3


def test_arrival_flies_on_then_hovers_at_exit_distance():
    c = core(exit_distance=1.0)
    c.set_tube(TUBE)
    c.on_own_pose([10.2, 0.0], 0.0, "world", 0.0, now=0.0)
    s = c.step(0.0)
    assert s.level == OK and "leaving" in s.message
    np.testing.assert_allclose(s.velocity, [1.0, 0.0])
    c.on_own_pose([11.5, 0.0], 0.0, "world", 0.0, now=0.0)
    s = c.step(0.0)
    assert not s.velocity.any() and "hovering 1.50 m past" in s.message


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.0])
def test_body_mode_rotates_scales_and_clips(yaw):
    c = core(cmd_mode="body", body_scale=0.5)
    c.set_tube(TUBE)
    c.on_own_pose([1.0, 0.0], yaw, "world", 0.0, now=0.0)
    s = c.step(0.0)
    np.testing.assert_allclose(s.velocity, [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.output, 0.5 * np.array([math.cos(yaw), -math.sin(yaw)]),
                               atol=1e-12)
    big = AgentCore(AgentConfig("a", 1.0, cmd_mode="body", body_scale=5.0), PARAMS)
    big.set_tube(TUBE)
    big.on_own_pose([1.0, 0.0], yaw, "world", 0.0, now=0.0)
    assert np.all(np.abs(big.step(0.0).output) <= 1.0)


@pytest.mark.parametrize("kw, message", [
    ({"max_speed": 0.0}, "max_speed: must be finite and > 0"),
    ({"pose_timeout": -1.0}, "pose_timeout"),
    ({"cmd_mode": "ned"}, "cmd_mode: must be one of"),
    ({"exit_distance": -1.0}, "exit_distance"),
])
def test_config_validation(kw, message):
    args = {"name": "a", "max_speed": 1.0, **kw}
    with pytest.raises(ValueError, match=message):
        AgentConfig(**args)
