"""CDR codecs (poses, twists, strings, polygons) against rclpy's own serialiser: what one
writes the other reads, field for field, and the byte counts agree (rclpy leaves padding
bytes uninitialised, so the bytes themselves are compared only through the messages they
decode to)."""

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped, PoseArray, PoseStamped, Transform, Twist
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from vtube_msgs_py import cdr
from vtube_msgs_py.conversions import (
    diagnostics,
    polygon_to_tube,
    pose_array_to_positions,
    position_to_pose_stamped,
    positions_to_pose_array,
    quaternion_to_yaw,
    seconds_to_time,
    tube_to_polygon,
    velocity_to_twist,
)
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.tube import Tube


@pytest.mark.parametrize("frame", ["world", "w", "map_frame", ""])
@pytest.mark.parametrize("yaw", [0.0, 1.2, -3.0])
def test_pose_stamped_bytes_match_rclpy(frame, yaw):
    msg = position_to_pose_stamped([1.5, -2.25], frame, Time(sec=12, nanosec=345), yaw=yaw)
    ours = cdr.encode_pose_stamped(12, 345, frame, 1.5, -2.25, yaw)
    assert len(ours) == len(serialize_message(msg))
    assert deserialize_message(ours, PoseStamped) == msg
    sec, nanosec, frame_id, pos, got_yaw = cdr.decode_pose_stamped(serialize_message(msg))
    assert (sec, nanosec, frame_id) == (12, 345, frame)
    np.testing.assert_array_equal(pos, [1.5, -2.25])
    assert got_yaw == pytest.approx(quaternion_to_yaw(msg.pose.orientation))
    back = deserialize_message(ours, PoseStamped)
    assert back.header.frame_id == frame and back.pose.position.y == -2.25


@pytest.mark.parametrize("frame", ["world", "abc", "abcd"])
@pytest.mark.parametrize("count", [0, 1, 20])
def test_pose_array_bytes_match_rclpy(frame, count):
    positions = np.random.default_rng(count).uniform(-9, 9, (count, 2))
    msg = positions_to_pose_array(positions, frame, Time(sec=3, nanosec=7))
    ours = cdr.encode_pose_array(3, 7, frame, positions)
    assert len(ours) == len(serialize_message(msg))
    assert deserialize_message(ours, PoseArray) == msg
    sec, nanosec, frame_id, got = cdr.decode_pose_array(serialize_message(msg))
    assert (sec, nanosec, frame_id) == (3, 7, frame)
    np.testing.assert_array_equal(got, positions)
    np.testing.assert_array_equal(pose_array_to_positions(deserialize_message(ours, PoseArray)),
                                  positions.reshape(-1, 2))


def test_garbage_is_rejected():
    with pytest.raises(ValueError, match="not a CDR message"):
        cdr.decode_pose_array(b"\x07\x07\x07\x07" + b"\x00" * 40)
    good = cdr.encode_pose_array(0, 0, "world", np.zeros((3, 2)))
    with pytest.raises(ValueError, match="3 poses do not fit"):
        cdr.decode_pose_array(good[:-10])
    with pytest.raises(ValueError, match="too short"):
        cdr.decode_pose_stamped(cdr.encode_pose_stamped(0, 0, "world", 1, 2)[:-8])


@pytest.mark.parametrize("v", [(0.3, -0.4), (0.0, 0.0), (-2.5, 1e-9)])
def test_twist_bytes_match_rclpy(v):
    msg = velocity_to_twist(v)
    ours = cdr.encode_twist(*v)
    assert deserialize_message(ours, Twist) == msg
    np.testing.assert_array_equal(cdr.decode_twist(serialize_message(msg)), v)


@pytest.mark.parametrize("text", ["go", "hold", "agent_0,agent_1,agent_2", ""])
def test_string_bytes_match_rclpy(text):
    ours = cdr.encode_string(text)
    assert deserialize_message(ours, String) == String(data=text)
    assert cdr.decode_string(serialize_message(String(data=text))) == text


@pytest.mark.parametrize("frame", ["world", "map", "abc"])
def test_polygon_bytes_match_rclpy(frame):
    tube = load_scenario("config/paper_sim.yaml").tube
    tube = Tube(tube.left, tube.right, frame)
    msg = tube_to_polygon(tube, seconds_to_time(12.5))
    ours = cdr.encode_polygon_stamped(12, 500_000_000, frame, tube.outline())
    # Point32 is float32 on the wire: compare what both decode to.
    assert deserialize_message(ours, PolygonStamped) == deserialize_message(
        serialize_message(msg), PolygonStamped)
    assert len(ours) == len(serialize_message(msg))
    assert polygon_to_tube(deserialize_message(ours, PolygonStamped)).frame_id == frame


def test_garbage_twists_and_strings_are_rejected():
    with pytest.raises(ValueError, match="not a CDR Twist"):
        cdr.decode_twist(b"\x00\x01\x00\x00" + b"\x00" * 10)
    with pytest.raises(ValueError, match="bad length"):
        cdr.decode_string(b"\x00\x01\x00\x00\xff\x00\x00\x00go\x00")


@pytest.mark.parametrize("statuses", [
    [],
    [(0, "vtube_agent: a", "flying", "a", {})],
    [(1, "vtube_agent: agent_0", "hovering: no tube received yet", "agent_0",
      {"state": "waiting", "slot": "", "control_period_p99_ms": "21.500", "neighbours": 3,
       "safety_radius": 0.25}),
     (2, "vtube_agent: b", "m\u00e9ssage", "b", {"k": "v", "kk": "vvv"})],
], ids=["none", "one", "several"])
def test_diagnostic_array_bytes_match_rclpy(statuses):
    stamp = Time(sec=7, nanosec=123456789)
    ours = cdr.encode_diagnostic_array(7, 123456789, "", statuses)
    back = deserialize_message(ours, DiagnosticArray)
    assert back.header.stamp == stamp and len(back.status) == len(statuses)
    for got, (level, name, message, hardware_id, values) in zip(back.status, statuses,
                                                                 strict=True):
        want = diagnostics(stamp, name, hardware_id, level, message, values).status[0]
        assert got == want
    msg = DiagnosticArray(header=back.header, status=back.status)
    assert len(ours) == len(serialize_message(msg))


@pytest.mark.parametrize("frame", ["world", "agent_0/base_link"])
def test_twist_stamped_clock_and_counts_match_rclpy(frame):
    """The sim clock's messages: stamped commands, /clock and the sim's counted instants."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import TwistStamped
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import UInt64MultiArray

    ours = cdr.encode_twist_stamped(12, 345, frame, 0.25, -1.5)
    msg = deserialize_message(ours, TwistStamped)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == \
        (12, 345, frame)
    assert (msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z) == (0.25, -1.5, 0.0)
    sec, nanosec, frame_id, v = cdr.decode_twist_stamped(serialize_message(msg))
    assert (sec, nanosec, frame_id, list(v)) == (12, 345, frame, [0.25, -1.5])
    t_ns = 7 * 10**9 + 123
    assert deserialize_message(cdr.encode_clock(t_ns), Clock).clock == Time(sec=7, nanosec=123)
    assert cdr.decode_clock(serialize_message(Clock(clock=Time(sec=7, nanosec=123)))) == t_ns
    values = [t_ns, 0, 3, 2**40]
    assert list(deserialize_message(cdr.encode_uint64_array(values), UInt64MultiArray).data) \
        == values
    assert list(cdr.decode_uint64_array(serialize_message(UInt64MultiArray(data=values)))) \
        == values


@pytest.mark.parametrize("names", [[], ["a"], ["agent_0", "cf12", "abc"], ["x" * 7] * 5])
@pytest.mark.parametrize("frame", ["world", ""])
def test_named_velocities_match_rclpy(names, frame):
    rng = np.random.default_rng(len(names))
    v = rng.normal(size=(len(names), 2))
    ours = cdr.encode_named_velocities(7, 123, frame, names, v)
    msg = deserialize_message(ours, MultiDOFJointTrajectory)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == \
        (7, 123, frame)
    assert list(msg.joint_names) == names and len(msg.points) == 1
    point = msg.points[0]
    assert [t.rotation.w for t in point.transforms] == [1.0] * len(names)
    np.testing.assert_array_equal(
        np.reshape([[t.linear.x, t.linear.y] for t in point.velocities], (-1, 2)), v)
    built = MultiDOFJointTrajectory(joint_names=names, points=[MultiDOFJointTrajectoryPoint(
        transforms=[Transform() for _ in names],
        velocities=[Twist() for _ in names])])
    built.header.frame_id, built.header.stamp.sec, built.header.stamp.nanosec = frame, 7, 123
    for twist, (x, y) in zip(built.points[0].velocities, v, strict=True):
        twist.linear.x, twist.linear.y = float(x), float(y)
    assert len(ours) == len(serialize_message(built))
    sec, nanosec, got_frame, got_names, got_v = cdr.decode_named_velocities(
        serialize_message(built))
    assert (sec, nanosec, got_frame, got_names) == (7, 123, frame, names)
    np.testing.assert_array_equal(got_v, v.reshape(-1, 2))


def test_garbage_named_velocities_are_rejected():
    good = cdr.encode_named_velocities(1, 2, "w", ["a", "b"], [[1, 2], [3, 4]])
    for bad in (good[:40], good[:-60], b"\x00\x01\x00\x00" + b"\xff" * 40):
        with pytest.raises(ValueError, match="MultiDOFJointTrajectory|CDR"):
            cdr.decode_named_velocities(bad)
    with pytest.raises(ValueError, match="2 names for 1 velocities"):
        cdr.encode_named_velocities(1, 2, "w", ["a", "b"], [[1, 2]])
