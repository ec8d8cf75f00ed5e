"""rosbag2 files through ``rosbags`` alone (no rclpy): an MCAP writer that Jazzy's
``ros2 bag`` reads, and a reader for any rosbag2 (sqlite3 or MCAP) that holds a tube and
pose topics.

Room: I/O. Messages go in as CDR bytes (``vtube_msgs_py.cdr`` builds the ones vtube writes,
byte for byte what rclpy would) and come out through the ``rosbags`` Jazzy typestore, but
for the many poses, which ``vtube_msgs_py.cdr`` decodes (rosbag2 holds CDR).

Where a bag holds the simulator's ground truth (``/vtube/ground_truth`` with its names on
``/vtube/agent_names``), trajectories are read from it: a live run is judged on where the
agents really were, not on what the (late, noisy) motion capture told them.

A bag survives the crash of its writer: :meth:`BagWriter.flush` closes the MCAP chunk
being filled and syncs it to disk (the recorder does so every second), and MCAP chunks are
self-contained. A bag whose writer never closed it (no ``metadata.yaml``, no MCAP summary,
perhaps a half-written last chunk) is read by :func:`recover`, which scans the file record
by record with the ``mcap`` library up to the first damaged one and writes a complete copy.
"""

from __future__ import annotations

import os
import re
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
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

from vtube_msgs_py import cdr
from vtube_msgs_py.exit_area import ExitArea, make_exit_area
from vtube_msgs_py.topics import (
    AGENT_NAMES_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    EXIT_SLOTS_TOPIC,
    EXIT_TOPIC,
    GO,
    GO_TIME_TOPIC,
    GROUND_TRUTH_TOPIC,
    TUBE_TOPIC,
)
from vtube_msgs_py.tube import Tube, TubeError

POSE_TYPE = "geometry_msgs/msg/PoseStamped"
POSE_ARRAY_TYPE = "geometry_msgs/msg/PoseArray"
TUBE_TYPE = "geometry_msgs/msg/PolygonStamped"
#: Pose topics whose last-but-one component names the agent: /<name>/pose,
#: /vrpn_mocap/<name>/pose, /<ns>/<name>/pose.
POSE_TOPIC = re.compile(r"^(?:/.*)?/(?P<name>[A-Za-z][A-Za-z0-9_]*)/pose$")

_INFINITE = QosTime(sec=9223372036, nsec=854775807)


def natural_key(name: str):
    """Sort key putting agent_2 before agent_10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


class BagError(ValueError):
    """A bag that cannot be written or analysed; the message names the path or topic."""


def typestore():
    """The ROS 2 Jazzy message types, as ``rosbags`` knows them."""
    return get_typestore(Stores.ROS2_JAZZY)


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
        self._typestore = typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections = {}

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        """Create the bag directory and start its MCAP file."""
        self._writer.open()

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

    def write_raw(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Write serialised CDR bytes at ``stamp_ns`` [ns]."""
        self._writer.write(self._connections[topic], stamp_ns, bytes(data))

    def flush(self) -> None:
        """Close the chunk being filled and sync the file: a crash from now on loses nothing
        written so far. (``rosbags`` closes a chunk only at 1 MiB; a short flight was then
        entirely in memory, 0 bytes on disk after a SIGKILL.)"""
        storage = self._writer.storage
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())


@dataclass
class Trajectories:
    """Poses read from a bag.

    Attributes:
        tube: The tube (first message on the tube topic).
        names: Agent names, sorted.
        times: Per agent, stamps ``(K_i,)`` [s] relative to ``t0``.
        positions: Per agent, ``(K_i, 2)`` [m].
        t0: Absolute time of the first pose [s].
        source: ``ground truth`` or ``pose topics``.
        go: When the swarm was told ``go`` on ``/vtube/command``, relative to ``t0`` [s]
            (None if the bag has no such command: the agents started on their own).
        recovered: How the bag was recovered, if its writer never closed it (else None).
        exit_area: The exit area of ``/vtube/exit`` and ``/vtube/exit_slots`` (their
            first messages), or None (none, or an empty polygon: agents flew on).
    """

    tube: Tube
    names: list[str]
    times: dict = field(default_factory=dict)
    positions: dict = field(default_factory=dict)
    t0: float = 0.0
    source: str = "pose topics"
    go: float | None = None
    recovered: str | None = None
    exit_area: ExitArea | None = None


def _stamp_ns(sec: int, nanosec: int, bag_ns: int) -> int:
    """A header stamp [ns]; a zero stamp is timed by the bag's receive time ``bag_ns``."""
    return sec * 1_000_000_000 + nanosec or bag_ns


def read_trajectories(path, tube_topic: str = TUBE_TOPIC) -> Trajectories:
    """Read the tube and every agent's poses from a rosbag2: the ground truth if the bag
    has it, else every ``PoseStamped`` topic named ``/<agent>/pose``.

    Poses are timed by their header stamps (simulation or mocap time); a pose with a zero
    stamp is timed by its bag receive time.

    Raises:
        BagError: unreadable bag, no tube, an invalid tube, no poses, or a pose in another
            frame than the tube's.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    if not is_complete(path):
        with tempfile.TemporaryDirectory() as tmp:
            note = recover(path, Path(tmp) / "bag")
            traj = read_trajectories(Path(tmp) / "bag", tube_topic)
        traj.recovered = note.line(path)
        return traj
    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            tube = _read_tube(reader, path, tube_topic)
            exit_area = _read_exit(reader, path, tube)
            go_ns = _read_go(reader)
            truth = _read_ground_truth(reader, path, tube)
            if truth is None:
                times, positions = _read_pose_topics(reader, path, tube)
                source = "pose topics"
            else:
                times, positions, source = truth
    except (AnyReaderError, ReaderError, OSError) as exc:
        raise BagError(f"{path}: not a readable rosbag2: {exc}") from None
    names = sorted((n for n in times if times[n]), key=natural_key)
    if not names:
        raise BagError(f"{path}: no {POSE_TYPE} topics named /<agent>/pose")
    t0_ns = min(times[n][0] for n in names)
    traj = Trajectories(tube=tube, names=names, t0=t0_ns * 1e-9, source=source,
                        go=None if go_ns is None else (go_ns - t0_ns) * 1e-9,
                        exit_area=exit_area)
    for n in names:
        stamps = np.asarray(times[n], dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        traj.times[n] = (stamps[order] - t0_ns) * 1e-9
        traj.positions[n] = np.asarray(positions[n], dtype=float)[order]
    return traj


def _messages(reader, connections):
    """The messages of these connections (none for none: ``rosbags`` reads every message
    when given an empty list)."""
    return reader.messages(connections=connections) if connections else iter(())


def _read_tube(reader, path: Path, tube_topic: str) -> Tube:
    conns = [c for c in reader.connections if c.topic == tube_topic]
    if not conns or conns[0].msgtype != TUBE_TYPE:
        raise BagError(f"{path}: no {TUBE_TYPE} topic {tube_topic!r} in the bag")
    for conn, _, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        try:
            return Tube.from_outline([[p.x, p.y] for p in msg.polygon.points],
                                     msg.header.frame_id)
        except TubeError as exc:
            raise BagError(f"{path}: {tube_topic}: {exc}") from None
    raise BagError(f"{path}: topic {tube_topic!r} has no messages")


def _first(reader, topic: str):
    conns = [c for c in reader.connections if c.topic == topic]
    for conn, _, raw in _messages(reader, conns):
        return reader.deserialize(raw, conn.msgtype)
    return None


def _read_exit(reader, path: Path, tube: Tube) -> ExitArea | None:
    area, slots = _first(reader, EXIT_TOPIC), _first(reader, EXIT_SLOTS_TOPIC)
    if area is None or not area.polygon.points or slots is None or not slots.poses:
        return None
    try:
        return make_exit_area(tube, [[p.x, p.y] for p in area.polygon.points],
                              [[p.position.x, p.position.y] for p in slots.poses])
    except TubeError as exc:
        raise BagError(f"{path}: {EXIT_TOPIC}: {exc}") from None


def _read_go(reader) -> int | None:
    """When go took effect [ns]: the instant the sim announced on ``/vtube/go_time`` (a
    simulated run), else the receive time of the first ``go`` on ``/vtube/command``, or
    None."""
    for conn in reader.connections:
        if conn.topic == GO_TIME_TOPIC:
            for _, _, raw in reader.messages(connections=[conn]):
                return cdr.decode_clock(raw)
    conns = [c for c in reader.connections if c.topic == COMMAND_TOPIC]
    for conn, bag_ns, raw in _messages(reader, conns):
        if reader.deserialize(raw, conn.msgtype).data.strip() == GO:
            return bag_ns
    return None


def _check_frame(path, topic, frame_id: str, tube: Tube) -> None:
    if frame_id and frame_id != tube.frame_id:
        raise BagError(f"{path}: {topic}: pose frame {frame_id!r} is not the tube "
                       f"frame {tube.frame_id!r}")


def _read_ground_truth(reader, path: Path, tube: Tube) -> tuple[dict, dict, str] | None:
    truth = [c for c in reader.connections
             if c.topic == GROUND_TRUTH_TOPIC and c.msgtype == POSE_ARRAY_TYPE]
    label = [c for c in reader.connections if c.topic == AGENT_NAMES_TOPIC]
    if not truth or not label:
        return None
    names = None
    for conn, _, raw in reader.messages(connections=label):
        names = [n for n in reader.deserialize(raw, conn.msgtype).data.split(",") if n]
    if not names:
        return None
    stamps: list[int] = []
    frames: list[np.ndarray] = []
    for conn, bag_ns, raw in reader.messages(connections=truth):
        # Straight from the CDR bytes, a frame at a time (rosbags' deserialiser and a
        # Python loop over the poses took most of a report's reading).
        try:
            sec, nanosec, frame, xy = cdr.decode_pose_array(raw)
        except ValueError as exc:
            raise BagError(f"{path}: {conn.topic}: {exc}") from None
        _check_frame(path, conn.topic, frame, tube)
        if len(xy) != len(names):
            raise BagError(f"{path}: {GROUND_TRUTH_TOPIC}: {len(xy)} poses for "
                           f"{len(names)} names on {AGENT_NAMES_TOPIC}")
        stamps.append(_stamp_ns(sec, nanosec, bag_ns))
        frames.append(xy)
    every = np.stack(frames) if frames else np.zeros((0, len(names), 2))
    return ({n: stamps for n in names}, {n: every[:, k] for k, n in enumerate(names)},
            "ground truth")


def _read_pose_topics(reader, path: Path, tube: Tube) -> tuple[dict, dict]:
    pose_conns: dict[str, list] = {}
    for c in reader.connections:
        match = POSE_TOPIC.match(c.topic)
        if c.msgtype == POSE_TYPE and match:
            pose_conns.setdefault(match["name"], []).append(c)
    times: dict[str, list] = {name: [] for name in pose_conns}
    positions: dict[str, list] = {name: [] for name in pose_conns}
    name_of = {c.id: name for name, cs in pose_conns.items() for c in cs}
    conns = [c for cs in pose_conns.values() for c in cs]
    for conn, bag_ns, raw in _messages(reader, conns):
        # Straight from the CDR bytes: rosbags' deserialiser took most of a judge's time.
        try:
            sec, nanosec, frame, position, _ = cdr.decode_pose_stamped(raw)
        except ValueError as exc:
            raise BagError(f"{path}: {conn.topic}: {exc}") from None
        _check_frame(path, conn.topic, frame, tube)
        name = name_of[conn.id]
        times[name].append(_stamp_ns(sec, nanosec, bag_ns))
        positions[name].append(position)
    return times, positions


def read_agent_diagnostics(path) -> dict:
    """The last ``/diagnostics`` values each agent reported, from a bag:
    ``{hardware_id: {key: value}}``."""
    last = {}
    with AnyReader([Path(path)], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == DIAGNOSTICS_TOPIC]
        for conn, _, raw in _messages(reader, conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            for status in msg.status:
                if status.name.startswith("vtube_agent: "):
                    last[status.hardware_id] = {kv.key: kv.value for kv in status.values}
    return last


# ------------------------------------------------------------------------------ recovery


@dataclass
class Recovery:
    """What :func:`recover` found."""

    messages: int
    topics: int
    lost_bytes: int  # after the last complete record
    reason: str  # why reading stopped ("" if the file was whole)
    skipped: list = field(default_factory=list)  # topics whose type is unknown

    def line(self, path) -> str:
        lost = f", {self.lost_bytes} bytes at the end unreadable ({self.reason})" \
            if self.lost_bytes else ""
        skipped = f"; not recovered (unknown types): {self.skipped}" if self.skipped else ""
        return (f"{path} was not closed by its writer: recovered {self.messages} messages on "
                f"{self.topics} topics{lost}{skipped}")


def mcap_file(path: Path) -> Path:
    """The MCAP file of a bag directory (or the file itself)."""
    if path.is_file():
        return path
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path}: no .mcap file in the bag directory")
    return files[0]


def is_complete(path: Path) -> bool:
    """Whether a bag was closed by its writer: it has ``metadata.yaml`` (and, for MCAP, the
    file ends with the MCAP magic). sqlite3 bags are taken as complete."""
    path = Path(path)
    if path.is_dir() and not (path / "metadata.yaml").exists() and not any(
            path.glob("*.mcap")):
        return True  # not a bag vtube writes: let the reader say what it is
    if path.is_dir() and not (path / "metadata.yaml").exists():
        return False
    for mcap in (path.glob("*.mcap") if path.is_dir() else []):
        with mcap.open("rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 8:
                return False
            f.seek(-8, os.SEEK_END)
            if f.read(8) != b"\x89MCAP0\r\n":
                return False
    return True


def recover(path, out) -> Recovery:
    """Read an unclosed bag's MCAP record by record up to the first damaged record, and
    write everything read as a complete bag at ``out`` (metadata included).

    Raises:
        BagError: no MCAP file, or ``out`` exists.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    source = mcap_file(Path(path))
    size = source.stat().st_size
    schemas, channels, messages = {}, {}, []
    reason, good = "", 0
    with source.open("rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
                good = f.tell()
        except (McapError, ValueError, EOFError, OSError, struct.error) as exc:
            # The mcap reader meets the cut as a short read (struct.error) or a bad record.
            reason = str(exc) or type(exc).__name__
    lost = size - good if reason else 0
    store = typestore()
    skipped = []
    with BagWriter(out) as bag:
        known = {}
        for cid, ch in channels.items():
            schema = schemas.get(ch.schema_id)
            msgtype = schema.name if schema else ""
            if msgtype not in store.types:
                skipped.append(ch.topic)
                continue
            offered = ch.metadata.get("offered_qos_profiles", "")
            bag.add_topic(ch.topic, msgtype, qos_metadata(
                latched="transient_local" in offered, reliable="best_effort" not in offered,
                depth=1))
            known[cid] = ch.topic
        count = 0
        for msg in messages:
            if msg.channel_id in known:
                bag.write_raw(known[msg.channel_id], msg.log_time, msg.data)
                count += 1
    return Recovery(messages=count, topics=len(known), lost_bytes=lost, reason=reason,
                    skipped=skipped)
