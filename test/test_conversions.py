"""Message conversions, built without rclpy.init(): round trips field by field."""

import math

import numpy as np
import pytest
from geometry_msgs.msg import PolygonStamped
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker

from vtube_msgs_py import conversions as cv
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.tube import TubeError

TUBE = load_scenario("config/paper_sim.yaml").tube


def test_tube_polygon_round_trip_through_cdr():
    msg = cv.tube_to_polygon(TUBE, cv.seconds_to_time(12.5))
    assert msg.header.frame_id == "world"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 500_000_000)
    outline = [(p.x, p.y, p.z) for p in msg.polygon.points]
    assert outline[0] == (-5.0, 5.0, 0.0) and outline[4] == (35.0, 5.0, 0.0)
    assert outline[5] == (35.0, -1.0, 0.0) and outline[-1] == (-5.0, -1.0, 0.0)
    back = cv.polygon_to_tube(deserialize_message(serialize_message(msg), PolygonStamped))
    # Point32 is float32 on the wire.
    np.testing.assert_allclose(back.left, TUBE.left, atol=1e-5)
    np.testing.assert_allclose(back.right, TUBE.right, atol=1e-5)
    assert back.frame_id == TUBE.frame_id


def test_polygon_with_odd_points_is_rejected():
    msg = cv.tube_to_polygon(TUBE)
    msg.polygon.points = msg.polygon.points[:-1]
    with pytest.raises(TubeError, match="needs an even number of points >= 4 .* got 9"):
        cv.polygon_to_tube(msg)


def test_markers():
    markers = cv.tube_to_markers(TUBE, positions=[[0, 0], [1, 1]], safety_radius=0.5,
                                 avoidance_radius=0.8).markers
    outline, sections = markers[0], markers[1]
    assert outline.type == Marker.LINE_STRIP and len(outline.points) == 11
    assert (outline.points[0].x, outline.points[-1].x) == (-5.0, -5.0)
    assert sections.type == Marker.LINE_LIST and len(sections.points) == 10
    discs = [m for m in markers if m.type == Marker.CYLINDER]
    assert len(discs) == 4
    assert {m.ns for m in discs} == {"vtube/safety", "vtube/avoidance"}
    assert sorted(m.scale.x for m in discs) == [1.0, 1.0, 1.6, 1.6]
    assert all(m.header.frame_id == "world" for m in markers)


def test_pose_and_twist_round_trips():
    pose = cv.position_to_pose_stamped([1.25, -2.5], "world", cv.seconds_to_time(3.0), yaw=0.7)
    np.testing.assert_array_equal(cv.pose_to_position(pose.pose), [1.25, -2.5])
    assert cv.quaternion_to_yaw(pose.pose.orientation) == pytest.approx(0.7)
    assert cv.time_to_seconds(pose.header.stamp) == 3.0
    twist = cv.velocity_to_twist([0.3, -0.4])
    np.testing.assert_array_equal(cv.twist_to_velocity(twist), [0.3, -0.4])
    assert twist.linear.z == 0.0 and twist.angular.z == 0.0
    arr = cv.positions_to_pose_array([[0, 1], [2, 3]], "world")
    np.testing.assert_array_equal(cv.pose_array_to_positions(arr), [[0, 1], [2, 3]])
    assert cv.time_to_nanoseconds(cv.seconds_to_time(1.000000001)) == 1_000_000_001


@pytest.mark.parametrize("yaw", [-3.0, -1.2, 0.0, 0.4, math.pi - 1e-9])
def test_yaw_round_trip(yaw):
    assert cv.quaternion_to_yaw(cv.yaw_to_quaternion(yaw)) == pytest.approx(yaw)
