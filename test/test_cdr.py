"""CDR pose codecs against rclpy's own serialiser: what one writes the other reads, field
for field, and the byte counts agree (rclpy leaves padding bytes uninitialised, so the
bytes themselves are compared only through the messages they decode to)."""

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.serialization import deserialize_message, serialize_message

from vtube_msgs_py import cdr
from vtube_msgs_py.conversions import (
    pose_array_to_positions,
    position_to_pose_stamped,
    positions_to_pose_array,
    quaternion_to_yaw,
)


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
