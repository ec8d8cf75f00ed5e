"""Conversions between vtube's domain objects and common_interfaces messages.

Room: layer 2, message conversions, nothing else. Builds message objects without
``rclpy.init()``. The readers are duck-typed, so they accept rclpy messages as well as the
message objects that ``rosbags`` deserialises from a bag.

Wire format of the tube topic (``geometry_msgs/msg/PolygonStamped``): the outline in order,
left vertices 0..N then right vertices N..0, z = 0, frame = the tube's frame. RViz and
Foxglove draw it as the tube's outline.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (
    Point,
    Point32,
    PolygonStamped,
    Pose,
    PoseArray,
    PoseStamped,
    Quaternion,
    Twist,
    Vector3,
)
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from vtube_msgs_py.exit_area import ExitArea, make_exit_area
from vtube_msgs_py.tube import Tube, TubeError

# ------------------------------------------------------------------------------- time


def seconds_to_time(seconds: float) -> Time:
    """``builtin_interfaces/Time`` from seconds (non-negative) [s]."""
    nanoseconds = int(round(seconds * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def time_to_seconds(stamp) -> float:
    """Seconds from a ``Time`` (or anything with ``sec`` and ``nanosec``) [s]."""
    return stamp.sec + stamp.nanosec * 1e-9


def time_to_nanoseconds(stamp) -> int:
    """Nanoseconds from a ``Time`` [ns]."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


# ------------------------------------------------------------------------------- tube


def tube_to_polygon(tube: Tube, stamp: Time | None = None) -> PolygonStamped:
    """The tube as its outline polygon (the ``/vtube/tube`` wire format)."""
    msg = PolygonStamped()
    msg.header = Header(frame_id=tube.frame_id, stamp=stamp or Time())
    msg.polygon.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in tube.outline()]
    return msg


def polygon_to_tube(msg) -> Tube:
    """The tube from its outline polygon (any object with ``polygon.points`` and
    ``header.frame_id``).

    Raises:
        TubeError: the point count is odd or below four, or the geometry is invalid.
    """
    return Tube.from_outline([[p.x, p.y] for p in msg.polygon.points], msg.header.frame_id)


def exit_to_messages(exit_area: ExitArea | None, frame_id: str,
                     stamp: Time | None = None) -> tuple[PolygonStamped, PoseArray]:
    """The exit area as ``/vtube/exit`` (its polygon) and ``/vtube/exit_slots`` (its slots in
    fill order), both stamped alike; no exit area: an empty polygon and no slots."""
    header = Header(frame_id=frame_id, stamp=stamp or Time())
    polygon = PolygonStamped(header=header)
    slots = PoseArray(header=header)
    if exit_area is not None:
        polygon.polygon.points = [Point32(x=float(x), y=float(y), z=0.0)
                                  for x, y in exit_area.polygon]
        slots.poses = [position_to_pose(p) for p in exit_area.slots]
    return polygon, slots


def messages_to_exit(tube: Tube, polygon, slots, safety_radius: float | None = None,
                     avoidance_radius: float | None = None) -> ExitArea | None:
    """The exit area of ``/vtube/exit`` and ``/vtube/exit_slots`` for a tube (None for an
    empty polygon), checked for the radii where given.

    Raises:
        TubeError: the two disagree (stamps or frames), or the area does not suit the tube
            or the radii; the message says why.
    """
    if not polygon.polygon.points:
        return None
    if (polygon.header.stamp.sec, polygon.header.stamp.nanosec) != (
            slots.header.stamp.sec, slots.header.stamp.nanosec):
        raise TubeError("exit: the area and its slots have different stamps (not one "
                        "description)")
    if polygon.header.frame_id != tube.frame_id:
        raise TubeError(f"exit: frame {polygon.header.frame_id!r} is not the tube frame "
                        f"{tube.frame_id!r}")
    return make_exit_area(tube, [[p.x, p.y] for p in polygon.polygon.points],
                          [[p.position.x, p.position.y] for p in slots.poses] or None,
                          safety_radius=safety_radius, avoidance_radius=avoidance_radius)


def tube_to_markers(tube: Tube, stamp: Time | None = None, positions=None,
                    safety_radius: float | None = None, avoidance_radius: float | None = None,
                    namespace: str = "vtube") -> MarkerArray:
    """Markers for RViz/Foxglove: the outline, the cross-sections and optional agent discs.

    Args:
        tube: The tube.
        stamp: Header stamp.
        positions: Optional agent positions ``(M, 2)`` [m]; with a radius, discs are drawn.
        safety_radius: ``r_s`` for red safety discs [m].
        avoidance_radius: ``r_a`` for translucent blue avoidance discs [m].
        namespace: Marker namespace.
    """
    header = Header(frame_id=tube.frame_id, stamp=stamp or Time())
    outline = Marker(header=header, ns=f"{namespace}/outline", id=0, type=Marker.LINE_STRIP,
                     action=Marker.ADD)
    outline.scale.x = 0.05
    outline.color = ColorRGBA(r=0.1, g=0.1, b=0.1, a=1.0)
    outline.pose.orientation.w = 1.0
    closed = np.vstack([tube.outline(), tube.outline()[:1]])
    outline.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in closed]
    sections = Marker(header=header, ns=f"{namespace}/sections", id=1, type=Marker.LINE_LIST,
                      action=Marker.ADD)
    sections.scale.x = 0.02
    sections.color = ColorRGBA(r=0.4, g=0.4, b=0.8, a=1.0)
    sections.pose.orientation.w = 1.0
    for left, right in zip(tube.left, tube.right, strict=True):
        sections.points += [Point(x=float(left[0]), y=float(left[1])),
                            Point(x=float(right[0]), y=float(right[1]))]
    markers = [outline, sections]
    if positions is not None:
        for radius, name, color in ((safety_radius, "safety", (0.9, 0.1, 0.1, 0.6)),
                                    (avoidance_radius, "avoidance", (0.1, 0.3, 0.9, 0.2))):
            if radius is None:
                continue
            for i, (x, y) in enumerate(np.asarray(positions, dtype=float).reshape(-1, 2)):
                disc = Marker(header=header, ns=f"{namespace}/{name}", id=i,
                              type=Marker.CYLINDER, action=Marker.ADD)
                disc.pose.position = Point(x=float(x), y=float(y), z=0.0)
                disc.pose.orientation.w = 1.0
                disc.scale = Vector3(x=2.0 * radius, y=2.0 * radius, z=0.01)
                disc.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3])
                markers.append(disc)
    return MarkerArray(markers=markers)


# ------------------------------------------------------------------------ poses, twists


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """Quaternion of a rotation by yaw about z [rad]."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def quaternion_to_yaw(q) -> float:
    """Yaw (rotation about z) of a quaternion [rad]."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def position_to_pose(position, yaw: float = 0.0) -> Pose:
    """A planar position ``(2,)`` [m] and yaw [rad] as a ``Pose`` at z = 0."""
    return Pose(position=Point(x=float(position[0]), y=float(position[1]), z=0.0),
                orientation=yaw_to_quaternion(yaw))


def position_to_pose_stamped(position, frame_id: str, stamp: Time | None = None,
                             yaw: float = 0.0) -> PoseStamped:
    """A planar position as ``PoseStamped``."""
    return PoseStamped(header=Header(frame_id=frame_id, stamp=stamp or Time()),
                       pose=position_to_pose(position, yaw))


def pose_to_position(pose) -> np.ndarray:
    """``(x, y)`` of a ``Pose`` [m]."""
    return np.array([pose.position.x, pose.position.y], dtype=float)


def positions_to_pose_array(positions, frame_id: str, stamp: Time | None = None) -> PoseArray:
    """Every agent's position ``(M, 2)`` as one ``PoseArray`` (the ``/vtube/poses`` format)."""
    return PoseArray(header=Header(frame_id=frame_id, stamp=stamp or Time()),
                     poses=[position_to_pose(p) for p in np.asarray(positions).reshape(-1, 2)])


def pose_array_to_positions(msg) -> np.ndarray:
    """Positions ``(M, 2)`` from a ``PoseArray`` [m]."""
    return np.array([[p.position.x, p.position.y] for p in msg.poses], dtype=float).reshape(-1, 2)


def velocity_to_twist(velocity) -> Twist:
    """A planar velocity ``(2,)`` [m/s] as ``Twist.linear`` (z and angular zero)."""
    msg = Twist()
    msg.linear = Vector3(x=float(velocity[0]), y=float(velocity[1]), z=0.0)
    return msg


def twist_to_velocity(msg) -> np.ndarray:
    """``(vx, vy)`` of a ``Twist`` [m/s]."""
    return np.array([msg.linear.x, msg.linear.y], dtype=float)


# -------------------------------------------------------------------------- diagnostics


def diagnostics(stamp: Time, name: str, hardware_id: str, level: int, message: str,
                values: dict) -> DiagnosticArray:
    """One ``DiagnosticStatus`` (level 0 OK, 1 WARN, 2 ERROR) in a ``DiagnosticArray``."""
    status = DiagnosticStatus(name=name, hardware_id=hardware_id, level=bytes([level]),
                              message=message,
                              values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
    return DiagnosticArray(header=Header(stamp=stamp), status=[status])


# ------------------------------------------------------------------------------- maps

#: Occupancy values (0..100) below this are free: map_server's default free_thresh, 0.196.
FREE_BELOW = 20


def occupancy_grid_to_arrays(msg) -> tuple[np.ndarray, float, tuple[float, float, float],
                                           str]:
    """A ``nav_msgs/OccupancyGrid`` as ``(blocked (height, width) bool with row 0 at the
    origin, resolution [m], origin (x, y, yaw) [m, rad], frame_id)``. Unknown (-1) and
    anything not below ``FREE_BELOW`` are blocked.

    Raises:
        ValueError: a grid whose data does not match its width and height.
    """
    info = msg.info
    data = np.asarray(msg.data, dtype=np.int16)
    if data.size != info.width * info.height or info.width < 2 or info.height < 2:
        raise ValueError(f"occupancy grid: {data.size} cells for {info.width} x "
                         f"{info.height}")
    blocked = ~((data >= 0) & (data < FREE_BELOW))
    origin = (float(info.origin.position.x), float(info.origin.position.y),
              quaternion_to_yaw(info.origin.orientation))
    return (blocked.reshape(info.height, info.width), float(info.resolution), origin,
            msg.header.frame_id)
