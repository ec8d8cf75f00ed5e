"""Pose messages (and the few others nodes send often) straight to and from their CDR wire
bytes, with numpy.

Room: layer 2, message conversions. rclpy needs about 200 us to deserialise a
``PoseArray`` of 20 poses into Python objects and 20 us for one ``PoseStamped``; at 120 Hz
in every agent process that alone eats a large share of a 2-core machine. Nodes therefore
take these two types raw (``raw=True``) and publish them as bytes, through the functions
here, which produce and accept exactly the bytes rclpy's serialiser does (a test checks it).

CDR: a 4-byte encapsulation header (``00 01 00 00`` little endian), then the fields with
each primitive aligned to its size, counted from the end of the header.
"""

from __future__ import annotations

import struct

import numpy as np

_LE_HEADER = b"\x00\x01\x00\x00"


def _align(offset: int, size: int) -> int:
    """Align a payload offset (counted from byte 4) to ``size``."""
    return 4 + ((offset - 4 + size - 1) // size) * size


def _encode_header(sec: int, nanosec: int, frame_id: str) -> bytearray:
    frame = frame_id.encode() + b"\x00"
    out = bytearray(_LE_HEADER)
    out += struct.pack("<iII", sec, nanosec, len(frame))
    out += frame
    return out


def _pad(out: bytearray, size: int) -> None:
    out += b"\x00" * (_align(len(out), size) - len(out))


def _decode_header(data) -> tuple[str, int, int, str, int]:
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"not a CDR message: header {bytes(data[:4]).hex()}")
    endian = "<" if data[1] == 1 else ">"
    sec, nanosec, length = struct.unpack_from(endian + "iII", data, 4)
    if length == 0 or 16 + length > len(data):
        raise ValueError(f"CDR message: bad frame_id length {length} in {len(data)} bytes")
    frame = bytes(data[16:16 + length - 1]).decode("utf-8", "replace")
    return endian, sec, nanosec, frame, 16 + length


def yaw_from_xyzw(x, y, z, w):
    """Yaw (rotation about z) of quaternions [rad]; works on arrays."""
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def encode_pose_stamped(sec: int, nanosec: int, frame_id: str, x: float, y: float,
                        yaw: float = 0.0) -> bytes:
    """``geometry_msgs/PoseStamped`` bytes of a planar pose (z = 0) [m, rad]."""
    out = _encode_header(sec, nanosec, frame_id)
    _pad(out, 8)
    out += struct.pack("<7d", x, y, 0.0, 0.0, 0.0, np.sin(0.5 * yaw), np.cos(0.5 * yaw))
    return bytes(out)


def decode_pose_stamped(data) -> tuple[int, int, str, np.ndarray, float]:
    """``(sec, nanosec, frame_id, position (2,) [m], yaw [rad])`` of PoseStamped bytes."""
    endian, sec, nanosec, frame, offset = _decode_header(data)
    offset = _align(offset, 8)
    if offset + 56 > len(data):
        raise ValueError(f"PoseStamped: {len(data)} bytes is too short")
    x, y, _, qx, qy, qz, qw = struct.unpack_from(endian + "7d", data, offset)
    return sec, nanosec, frame, np.array([x, y]), float(yaw_from_xyzw(qx, qy, qz, qw))


def encode_pose_array(sec: int, nanosec: int, frame_id: str, positions) -> bytes:
    """``geometry_msgs/PoseArray`` bytes of planar positions ``(K, 2)`` [m], identity
    orientations."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    out = _encode_header(sec, nanosec, frame_id)
    _pad(out, 4)
    out += struct.pack("<I", len(positions))
    if len(positions):
        _pad(out, 8)
    poses = np.zeros((len(positions), 7), "<f8")
    poses[:, :2] = positions
    poses[:, 6] = 1.0
    out += poses.tobytes()
    return bytes(out)


def decode_pose_array(data) -> tuple[int, int, str, np.ndarray]:
    """``(sec, nanosec, frame_id, positions (K, 2) [m])`` of PoseArray bytes."""
    endian, sec, nanosec, frame, offset = _decode_header(data)
    offset = _align(offset, 4)
    (count,) = struct.unpack_from(endian + "I", data, offset)
    if count == 0:
        return sec, nanosec, frame, np.zeros((0, 2))
    offset = _align(offset + 4, 8)
    if offset + 56 * count > len(data):
        raise ValueError(f"PoseArray: {count} poses do not fit in {len(data)} bytes")
    poses = np.frombuffer(data, endian + "f8", count=7 * count, offset=offset).reshape(count, 7)
    return sec, nanosec, frame, poses[:, :2].astype(float)


def encode_twist(vx: float, vy: float) -> bytes:
    """``geometry_msgs/Twist`` bytes of a planar velocity [m/s] (z and angular zero)."""
    return _LE_HEADER + struct.pack("<6d", vx, vy, 0.0, 0.0, 0.0, 0.0)


def decode_twist(data) -> np.ndarray:
    """``(vx, vy)`` [m/s] of Twist bytes."""
    if len(data) < 52 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"Twist: not a CDR Twist of {len(data)} bytes")
    endian = "<" if data[1] == 1 else ">"
    return np.array(struct.unpack_from(endian + "2d", data, 4))


def encode_twist_stamped(sec: int, nanosec: int, frame_id: str, vx: float,
                         vy: float) -> bytes:
    """``geometry_msgs/TwistStamped`` bytes of a planar velocity [m/s] stamped
    ``sec.nanosec`` (z and angular zero)."""
    out = _encode_header(sec, nanosec, frame_id)
    _pad(out, 8)
    out += struct.pack("<6d", vx, vy, 0.0, 0.0, 0.0, 0.0)
    return bytes(out)


def decode_twist_stamped(data) -> tuple[int, int, str, np.ndarray]:
    """``(sec, nanosec, frame_id, (vx, vy) [m/s])`` of TwistStamped bytes."""
    endian, sec, nanosec, frame, offset = _decode_header(data)
    offset = _align(offset, 8)
    if offset + 48 > len(data):
        raise ValueError(f"TwistStamped: {len(data)} bytes, need {offset + 48}")
    return sec, nanosec, frame, np.array(struct.unpack_from(endian + "2d", data, offset))


def encode_clock(nanoseconds: int) -> bytes:
    """``rosgraph_msgs/Clock`` bytes of a time [ns]."""
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return _LE_HEADER + struct.pack("<iI", sec, nanosec)


def decode_clock(data) -> int:
    """The time of ``rosgraph_msgs/Clock`` bytes [ns]."""
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"Clock: not a CDR Clock of {len(data)} bytes")
    sec, nanosec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def encode_uint64_array(values) -> bytes:
    """``std_msgs/UInt64MultiArray`` bytes (no layout dimensions) of integers."""
    values = np.asarray(values, dtype="<u8")
    return (_LE_HEADER + struct.pack("<III", 0, 0, len(values)) + b"\x00" * 4
            + values.tobytes())


def decode_uint64_array(data) -> np.ndarray:
    """The integers of ``std_msgs/UInt64MultiArray`` bytes (its layout is ignored)."""
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"UInt64MultiArray: not a CDR message of {len(data)} bytes")
    endian = "<" if data[1] == 1 else ">"
    (dims,) = struct.unpack_from(endian + "I", data, 4)
    offset = 8
    for _ in range(dims):  # label (string), size, stride
        (length,) = struct.unpack_from(endian + "I", data, offset)
        offset = _align(offset + 4 + length, 4) + 8
    offset += 4  # data_offset
    (n,) = struct.unpack_from(endian + "I", data, offset)
    offset = _align(offset + 4, 8)
    if offset + 8 * n > len(data):
        raise ValueError(f"UInt64MultiArray: {n} values in {len(data)} bytes")
    return np.frombuffer(bytes(data[offset:offset + 8 * n]), dtype=endian + "u8").astype(
        np.int64)


def encode_string(text: str) -> bytes:
    """``std_msgs/String`` bytes."""
    raw = text.encode() + b"\x00"
    return _LE_HEADER + struct.pack("<I", len(raw)) + raw


def decode_string(data) -> str:
    """The text of ``std_msgs/String`` bytes."""
    if len(data) < 9 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"String: not a CDR String of {len(data)} bytes")
    endian = "<" if data[1] == 1 else ">"
    (length,) = struct.unpack_from(endian + "I", data, 4)
    if length == 0 or 8 + length > len(data):
        raise ValueError(f"String: bad length {length} in {len(data)} bytes")
    return bytes(data[8:8 + length - 1]).decode("utf-8", "replace")


def _put_string(out: bytearray, text: str) -> None:
    raw = text.encode() + b"\x00"
    _pad(out, 4)
    out += struct.pack("<I", len(raw))
    out += raw


def encode_diagnostic_array(sec: int, nanosec: int, frame_id: str, statuses) -> bytes:
    """``diagnostic_msgs/DiagnosticArray`` bytes of ``statuses``, each ``(level, name,
    message, hardware_id, values)`` (level 0 OK, 1 WARN, 2 ERROR; ``values`` a dict, each
    value sent as ``str(value)``): an agent's status of 17 KeyValues in about 33 us, where
    building the message and rclpy's serialiser took about 84 us (on a loaded 2-core VM);
    a host of 25 agents publishes one array a second instead of 25 messages."""
    out = _encode_header(sec, nanosec, frame_id)
    _pad(out, 4)
    out += struct.pack("<I", len(statuses))
    for level, name, message, hardware_id, values in statuses:
        out += bytes([level])
        for text in (name, message, hardware_id):
            _put_string(out, text)
        _pad(out, 4)
        out += struct.pack("<I", len(values))
        for key, value in values.items():
            _put_string(out, key)
            _put_string(out, str(value))
    return bytes(out)


def encode_polygon_stamped(sec: int, nanosec: int, frame_id: str, points) -> bytes:
    """``geometry_msgs/PolygonStamped`` bytes of planar points ``(K, 2)`` [m] (z = 0,
    float32 on the wire)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    out = _encode_header(sec, nanosec, frame_id)
    _pad(out, 4)
    out += struct.pack("<I", len(points))
    xyz = np.zeros((len(points), 3), "<f4")
    xyz[:, :2] = points
    out += xyz.tobytes()
    return bytes(out)


def encode_named_velocities(sec: int, nanosec: int, frame_id: str, names,
                            velocities) -> bytes:
    """``trajectory_msgs/MultiDOFJointTrajectory`` bytes of one instant's planar velocities
    ``(K, 2)`` [m/s] of the bodies ``names`` (``joint_names``): one point, identity
    transforms, the velocities as twists (z and angular zero), no accelerations,
    ``time_from_start`` zero; stamped ``sec.nanosec``."""
    velocities = np.asarray(velocities, dtype=float).reshape(-1, 2)
    k = len(velocities)
    if len(names) != k:
        raise ValueError(f"named velocities: {len(names)} names for {k} velocities")
    out = _encode_header(sec, nanosec, frame_id)
    _pad(out, 4)
    out += struct.pack("<I", k)
    for name in names:
        _put_string(out, name)
    _pad(out, 4)
    out += struct.pack("<II", 1, k)  # one point; its k transforms
    if k:
        _pad(out, 8)
        transforms = np.zeros((k, 7), "<f8")
        transforms[:, 6] = 1.0
        out += transforms.tobytes()
    out += struct.pack("<I", k)  # aligned: 7 doubles a transform
    if k:
        _pad(out, 8)
        twists = np.zeros((k, 6), "<f8")
        twists[:, :2] = velocities
        out += twists.tobytes()
    out += struct.pack("<IiI", 0, 0, 0)  # no accelerations; time_from_start 0
    return bytes(out)


def decode_named_velocities(data) -> tuple[int, int, str, list[str], np.ndarray]:
    """``(sec, nanosec, frame_id, names, velocities (K, 2) [m/s])`` of the first point of
    ``trajectory_msgs/MultiDOFJointTrajectory`` bytes (see
    :func:`encode_named_velocities`)."""
    endian, sec, nanosec, frame, offset = _decode_header(data)
    try:
        offset = _align(offset, 4)
        (k,) = struct.unpack_from(endian + "I", data, offset)
        offset += 4
        names = []
        for _ in range(k):
            offset = _align(offset, 4)
            (length,) = struct.unpack_from(endian + "I", data, offset)
            if length == 0 or offset + 4 + length > len(data):
                raise ValueError(f"bad joint name length {length}")
            names.append(bytes(data[offset + 4:offset + 3 + length]).decode("utf-8",
                                                                             "replace"))
            offset += 4 + length
        offset = _align(offset, 4)
        (points,) = struct.unpack_from(endian + "I", data, offset)
        if points == 0:
            raise ValueError("no point")
        (transforms,) = struct.unpack_from(endian + "I", data, offset + 4)
        offset += 8
        if transforms:
            offset = _align(offset, 8) + 56 * transforms
        offset = _align(offset, 4)
        (count,) = struct.unpack_from(endian + "I", data, offset)
        offset += 4
        if count != k:
            raise ValueError(f"{count} velocities for {k} joint names")
        if k:
            offset = _align(offset, 8)
            if offset + 48 * k > len(data):
                raise ValueError(f"{k} velocities do not fit in {len(data)} bytes")
            twists = np.frombuffer(data, endian + "f8", count=6 * k, offset=offset)
            velocities = twists.reshape(k, 6)[:, :2].astype(float)
        else:
            velocities = np.zeros((0, 2))
    except struct.error as exc:
        raise ValueError(f"MultiDOFJointTrajectory: {len(data)} bytes is too short") from exc
    except ValueError as exc:
        raise ValueError(f"MultiDOFJointTrajectory: {exc}") from exc
    return sec, nanosec, frame, names, velocities
