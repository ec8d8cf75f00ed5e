"""rosbag2 files through ``rosbags``: an MCAP writer that Jazzy's ``ros2 bag`` reads, and a
reader for any rosbag2 (sqlite3 or MCAP) that holds a tube and pose topics.

Room: I/O. Messages are serialised with rclpy's CDR serialiser (the bytes ``ros2 bag
record`` would store) and deserialised with the ``rosbags`` Jazzy typestore, so reading
needs no ROS graph.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import ReaderError, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from vtube_msgs_py.conversions import polygon_to_tube, time_to_nanoseconds
from vtube_msgs_py.qos import TUBE_TOPIC
from vtube_msgs_py.tube import Tube, TubeError

POSE_TYPE = "geometry_msgs/msg/PoseStamped"
TUBE_TYPE = "geometry_msgs/msg/PolygonStamped"
#: Pose topics whose last-but-one component names the agent: /<name>/pose,
#: /vrpn_mocap/<name>/pose, /<ns>/<name>/pose.
POSE_TOPIC = re.compile(r"^(?:/.*)?/(?P<name>[A-Za-z][A-Za-z0-9_]*)/pose$")

_INFINITE = QosTime(sec=9223372036, nsec=854775807)
_DEFAULT = QosTime(sec=0, nsec=0)


def natural_key(name: str):
    """Sort key putting agent_2 before agent_10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


class BagError(ValueError):
    """A bag that cannot be written or analysed; the message names the path or topic."""


def qos_metadata(latched: bool, reliable: bool = True, depth: int = 1) -> Qos:
    """The offered QoS recorded for a topic (``ros2 bag play`` replays latched topics
    transient-local from it)."""
    return Qos(
        history=QosHistory.KEEP_LAST, depth=depth,
        reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=_INFINITE, lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)


class BagWriter:
    """A rosbag2 (MCAP storage, metadata version 9) writer; use as a context manager.

    Args:
        path: Bag directory to create; must not exist.
    """

    def __init__(self, path):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: already exists; choose a new output directory")
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections = {}

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Finish the bag (writes the MCAP summary and metadata.yaml); idempotent."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def add_topic(self, topic: str, msgtype: str, qos: Qos | None = None) -> None:
        """Declare a topic of type ``msgtype`` (e.g. ``geometry_msgs/msg/Twist``)."""
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=self._typestore,
                offered_qos_profiles=[qos or qos_metadata(latched=False)])

    def write(self, topic: str, stamp_ns: int, msg) -> None:
        """Serialise an rclpy message and write it at ``stamp_ns`` [ns]."""
        self._writer.write(self._connections[topic], stamp_ns, serialize_message(msg))

    def write_raw(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Write already serialised CDR bytes."""
        self._writer.write(self._connections[topic], stamp_ns, bytes(data))


@dataclass
class Trajectories:
    """Poses read from a bag.

    Attributes:
        tube: The tube (first message on the tube topic).
        names: Agent names, sorted.
        times: Per agent, stamps ``(K_i,)`` [s] relative to ``t0``.
        positions: Per agent, ``(K_i, 2)`` [m].
        t0: Absolute time of the first pose [s].
    """

    tube: Tube
    names: list[str]
    times: dict = field(default_factory=dict)
    positions: dict = field(default_factory=dict)
    t0: float = 0.0


def read_trajectories(path, tube_topic: str = TUBE_TOPIC) -> Trajectories:
    """Read the tube and every agent's ``PoseStamped`` topic from a rosbag2.

    Poses are timed by their header stamps (simulation or mocap time); a pose with a zero
    stamp is timed by its bag receive time.

    Raises:
        BagError: unreadable bag, no tube, an invalid tube, no pose topics, or a pose in
            another frame than the tube's.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    typestore = get_typestore(Stores.ROS2_JAZZY)
    try:
        with AnyReader([path], default_typestore=typestore) as reader:
            tube_conns = [c for c in reader.connections if c.topic == tube_topic]
            if not tube_conns or tube_conns[0].msgtype != TUBE_TYPE:
                raise BagError(f"{path}: no {TUBE_TYPE} topic {tube_topic!r} in the bag")
            tube = None
            for conn, _, raw in reader.messages(connections=tube_conns):
                try:
                    tube = polygon_to_tube(reader.deserialize(raw, conn.msgtype))
                except TubeError as exc:
                    raise BagError(f"{path}: {tube_topic}: {exc}") from None
                break
            if tube is None:
                raise BagError(f"{path}: topic {tube_topic!r} has no messages")
            pose_conns = {}
            for c in reader.connections:
                match = POSE_TOPIC.match(c.topic)
                if c.msgtype == POSE_TYPE and match:
                    pose_conns.setdefault(match["name"], []).append(c)
            if not pose_conns:
                raise BagError(f"{path}: no {POSE_TYPE} topics named /<agent>/pose")
            times = {name: [] for name in pose_conns}
            positions = {name: [] for name in pose_conns}
            name_of = {c.id: name for name, cs in pose_conns.items() for c in cs}
            conns = [c for cs in pose_conns.values() for c in cs]
            for conn, bag_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                if msg.header.frame_id and msg.header.frame_id != tube.frame_id:
                    raise BagError(
                        f"{path}: {conn.topic}: pose frame {msg.header.frame_id!r} is not the "
                        f"tube frame {tube.frame_id!r}")
                stamp = time_to_nanoseconds(msg.header.stamp) or bag_ns
                name = name_of[conn.id]
                times[name].append(stamp)
                positions[name].append((msg.pose.position.x, msg.pose.position.y))
    except (AnyReaderError, ReaderError, OSError) as exc:
        raise BagError(f"{path}: not a readable rosbag2: {exc}") from None
    names = sorted((n for n in times if times[n]), key=natural_key)
    t0_ns = min(times[n][0] for n in names) if names else 0
    traj = Trajectories(tube=tube, names=names, t0=t0_ns * 1e-9)
    for n in names:
        order = np.argsort(np.asarray(times[n], dtype=np.int64), kind="stable")
        traj.times[n] = (np.asarray(times[n], dtype=np.int64)[order] - t0_ns) * 1e-9
        traj.positions[n] = np.asarray(positions[n], dtype=float)[order]
    return traj
