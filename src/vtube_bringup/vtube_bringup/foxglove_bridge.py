"""``vtube-foxglove``: a live view of the swarm in Foxglove (or Lichtblick), through the
``foxglove-sdk`` WebSocket server (subprotocol ``foxglove.sdk.v1``).

Room: node. Subscribes to the tube (latched), ``/diagnostics``, the swarm command and the
agents' poses: for every agent that reports on ``/diagnostics``, the pose topic it says it
reads (the lab's, wall clock), and the sim's frame of every body (``/vtube/bodies`` in the
order of the latched ``/vtube/agent_names``: on simulated time the agents have no pose
topics of their own). Serves:

* ``/vtube/tube``: the tube's ``geometry_msgs/msg/PolygonStamped`` as received (CDR);
* ``/vtube/scene/tube``: a ``foxglove.SceneUpdate`` of lines: outline and cross-sections,
  and the exit area (``/vtube/exit``) with a cross on each parking slot;
* ``/vtube/scene/agents``: a ``foxglove.SceneUpdate`` at ``rate``: each agent's safety disc,
  coloured by its state (flying green, waiting blue, holding yellow, arrived grey,
  parking teal, parked and landed dark grey, hovering orange, error red), and its name;
* ``/vtube/agents``: JSON, each agent's last status (level, state, message, values);
* ``/vtube/command``: JSON, the swarm command.

The tube and the command are latched: they are sent again to every new subscriber.
Open Foxglove, "Open connection", Foxglove WebSocket, ``ws://HOST:PORT``, and add a 3D panel
with the ``world`` frame (the tube's).
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass

import foxglove
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from geometry_msgs.msg import PolygonStamped, PoseArray, PoseStamped
from rclpy.serialization import deserialize_message
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import String

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_pose_array, decode_pose_stamped, decode_string
from vtube_msgs_py.conversions import messages_to_exit, polygon_to_tube
from vtube_msgs_py.node_support import TickingNode, declare_settings, spin_node
from vtube_msgs_py.settings import Settings, setting
from vtube_msgs_py.topics import (
    AGENT_NAMES_TOPIC,
    BODIES_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    EXIT_SLOTS_TOPIC,
    EXIT_TOPIC,
    TUBE_TOPIC,
)
from vtube_msgs_py.tube import TubeError

#: State colours (r, g, b) of the agents' discs.
STATE_COLOURS = {"flying": (0.1, 0.7, 0.2), "waiting": (0.2, 0.4, 0.9),
                 "holding": (0.95, 0.8, 0.1), "arrived": (0.6, 0.6, 0.6),
                 "parking": (0.1, 0.6, 0.6), "parked": (0.35, 0.35, 0.35),
                 "landed": (0.2, 0.2, 0.2), "hovering": (1.0, 0.5, 0.0),
                 "error": (0.9, 0.1, 0.1)}
LEVEL_NAMES = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


@dataclass(frozen=True)
class FoxgloveParams(Settings):
    SECTION = "parameter"

    host: str = setting("127.0.0.1", "address the WebSocket server listens on (0.0.0.0: "
                        "every interface)")
    port: int = setting(8765, "WebSocket port (0: any free one)", "", 0, 65535)
    rate: float = setting(10.0, "agents' scene update rate", "Hz", 0.5, 100.0)


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _exit_lines(exit_area) -> list:
    """The exit area's outline and a cross on each slot (``r_a / 2`` wide arms: 0.1 m)."""
    outline = [Point3(x=float(x), y=float(y), z=0.0) for x, y in exit_area.polygon]
    outline.append(outline[0])
    crosses = []
    for x, y in exit_area.slots:
        for dx, dy in ((0.1, 0.0), (0.0, 0.1)):
            crosses += [Point3(x=float(x - dx), y=float(y - dy), z=0.0),
                        Point3(x=float(x + dx), y=float(y + dy), z=0.0)]
    green = Color(r=0.1, g=0.6, b=0.2, a=1.0)
    return [LinePrimitive(type=LinePrimitiveLineType.LineStrip, points=outline, thickness=0.04,
                          color=green),
            LinePrimitive(type=LinePrimitiveLineType.LineList, points=crosses,
                          thickness=0.02, color=green)]


def tube_scene(tube, ns: int, exit_area=None) -> SceneUpdate:
    """The tube as lines: the outline and every cross-section; the exit area and its
    slots where there is one."""
    outline = [Point3(x=float(x), y=float(y), z=0.0) for x, y in tube.outline()]
    outline.append(outline[0])
    sections = []
    for left, right in zip(tube.left, tube.right, strict=True):
        sections += [Point3(x=float(left[0]), y=float(left[1]), z=0.0),
                     Point3(x=float(right[0]), y=float(right[1]), z=0.0)]
    return SceneUpdate(entities=[SceneEntity(
        timestamp=_stamp(ns), frame_id=tube.frame_id, id="tube", lines=[
            LinePrimitive(type=LinePrimitiveLineType.LineStrip, points=outline, thickness=0.05,
                          color=Color(r=0.1, g=0.1, b=0.1, a=1.0)),
            LinePrimitive(type=LinePrimitiveLineType.LineList, points=sections,
                          thickness=0.02, color=Color(r=0.4, g=0.4, b=0.8, a=1.0)),
            *([] if exit_area is None else _exit_lines(exit_area))])])


def agents_scene(agents: dict, frame_id: str, ns: int) -> SceneUpdate:
    """Each agent ``{name: (position, safety radius, state)}`` as a disc and a label."""
    entities = []
    for name, (position, radius, state) in sorted(agents.items()):
        r, g, b = STATE_COLOURS.get(state, (0.5, 0.5, 0.5))
        pose = Pose(position=Vector3(x=float(position[0]), y=float(position[1]), z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        label = Pose(position=Vector3(x=float(position[0]), y=float(position[1]),
                                      z=0.3), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        entities.append(SceneEntity(
            timestamp=_stamp(ns), frame_id=frame_id, id=name,
            cylinders=[CylinderPrimitive(pose=pose, size=Vector3(x=2 * radius, y=2 * radius,
                                                                 z=0.05),
                                         bottom_scale=1.0, top_scale=1.0,
                                         color=Color(r=r, g=g, b=b, a=0.6))],
            texts=[TextPrimitive(pose=label, billboard=True, font_size=14.0,
                                 scale_invariant=True, text=f"{name} ({state})",
                                 color=Color(r=0.0, g=0.0, b=0.0, a=1.0))]))
    return SceneUpdate(entities=entities)


class _Latch(foxglove.ServerListener):
    """Sends the latched channels again to each new subscriber."""

    def __init__(self, bridge):
        self.bridge = bridge

    def on_subscribe(self, client, channel) -> None:
        self.bridge.resend(channel.topic)


class FoxgloveBridge(TickingNode):
    """The swarm, live, on a Foxglove WebSocket server."""

    sim_turn_period = 0.02  # [s, wall] on simulated time: see TickingNode

    def __init__(self, **kwargs):
        super().__init__("vtube_foxglove", **kwargs)
        p = declare_settings(self, FoxgloveParams)
        self.lock = threading.Lock()
        msgdef, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(
            "geometry_msgs/msg/PolygonStamped", ros_version=2)
        self.tube_channel = foxglove.Channel(
            TUBE_TOPIC, message_encoding="cdr",
            schema=foxglove.Schema(name="geometry_msgs/msg/PolygonStamped", encoding="ros2msg",
                                   data=msgdef.encode()))
        self.tube_scene_channel = SceneUpdateChannel("/vtube/scene/tube")
        self.agents_channel = SceneUpdateChannel("/vtube/scene/agents")
        self.status_channel = foxglove.Channel("/vtube/agents")
        self.command_channel = foxglove.Channel("/vtube/command")
        self.tube = None
        self.tube_raw = None
        self.exit_msgs = [None, None]
        self.exit_area = None
        self.command = None
        self.statuses = {}  # name: status dict
        self.poses = {}  # name: position
        self.subscribed = {}  # name: pose topic
        self.body_names: list[str] = []  # the rows of BODIES_TOPIC
        try:
            self.server = foxglove.start_server(name="vtube", host=p.host, port=p.port,
                                                server_listener=_Latch(self))
        except RuntimeError as exc:  # foxglove-sdk's FoxgloveError, e.g. a busy port
            raise OSError(f"parameter port: cannot serve on {p.host}:{p.port}: {exc}") from None
        self.port = self.server.port
        self.get_logger().info(f"Foxglove WebSocket on ws://{p.host}:{self.port}")
        self.subscribe(PolygonStamped, TUBE_TOPIC, self._on_tube, qos.TUBE_QOS, raw=True)
        self.subscribe(String, COMMAND_TOPIC, self._on_command, qos.LATCHED_QOS, raw=True)
        self.subscribe(PolygonStamped, EXIT_TOPIC, lambda m: self._on_exit(0, m), qos.TUBE_QOS)
        self.subscribe(PoseArray, EXIT_SLOTS_TOPIC, lambda m: self._on_exit(1, m),
                       qos.TUBE_QOS)
        self.subscribe(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics,
                       qos.DIAGNOSTICS_QOS)
        self.subscribe(String, AGENT_NAMES_TOPIC, self._on_names, qos.LATCHED_QOS, raw=True)
        self.subscribe(PoseArray, BODIES_TOPIC, self._on_bodies, qos.SIM_POSE_QOS, raw=True)
        self.every(1.0 / p.rate, self._publish_agents)

    # ------------------------------------------------------------------ inputs
    def _on_tube(self, data: bytes) -> None:
        try:
            tube = polygon_to_tube(deserialize_message(data, PolygonStamped))
        except TubeError as exc:
            self.get_logger().error(f"an invalid tube on {TUBE_TOPIC}: {exc}")
            return
        with self.lock:
            self.tube, self.tube_raw = tube, bytes(data)
        self._on_exit(None, None)
        self.resend(TUBE_TOPIC)
        self.resend("/vtube/scene/tube")

    def _on_exit(self, which, msg) -> None:
        if which is not None:
            self.exit_msgs[which] = msg
        polygon, slots = self.exit_msgs
        if self.tube is None or polygon is None or slots is None:
            return
        try:
            area = messages_to_exit(self.tube, polygon, slots)
        except TubeError as exc:
            self.get_logger().error(f"an invalid exit area on {EXIT_TOPIC}: {exc}")
            return
        with self.lock:
            self.exit_area = area
        if which is not None:
            self.resend("/vtube/scene/tube")

    def _on_command(self, data: bytes) -> None:
        with self.lock:
            self.command = decode_string(data)
        self.resend("/vtube/command")

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if not status.name.startswith("vtube_agent: "):
                continue
            values = {kv.key: kv.value for kv in status.values}
            name = status.hardware_id
            level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
            self.statuses[name] = {"name": name, "level": LEVEL_NAMES.get(level, str(level)),
                                   "state": values.get("state", ""),
                                   "message": status.message, "values": values}
            topic = values.get("pose_topic")
            if topic and name not in self.subscribed:
                self.subscribed[name] = topic
                self.subscribe(PoseStamped, topic,
                               lambda data, n=name: self._on_pose(n, data), qos.POSE_QOS,
                               raw=True)
            self.status_channel.log(self.statuses[name], log_time=self.stamp_ns())

    def _on_names(self, data: bytes) -> None:
        self.body_names = decode_string(data).split(",")

    def _on_bodies(self, data: bytes) -> None:
        """The sim's frame of every body: each named body the frame sees is where its
        agent is (a body it misses, NaN, keeps its last place)."""
        try:
            positions = decode_pose_array(data)[3]
        except ValueError:
            return
        for name, position in zip(self.body_names, positions, strict=False):
            if name and np.isfinite(position).all():
                self.poses[name] = position

    def _on_pose(self, name: str, data: bytes) -> None:
        try:
            self.poses[name] = decode_pose_stamped(data)[3]
        except ValueError:
            pass

    # ------------------------------------------------------------------ outputs
    def resend(self, topic: str) -> None:
        """Log the latched value of a channel again (a new subscriber gets it)."""
        ns = self.stamp_ns()
        with self.lock:
            if topic == TUBE_TOPIC and self.tube_raw is not None:
                self.tube_channel.log(self.tube_raw, log_time=ns)
            elif topic == "/vtube/scene/tube" and self.tube is not None:
                self.tube_scene_channel.log(tube_scene(self.tube, ns, self.exit_area),
                                            log_time=ns)
            elif topic == "/vtube/command" and self.command is not None:
                self.command_channel.log({"command": self.command}, log_time=ns)

    def _publish_agents(self, now: float) -> None:
        frame = self.tube.frame_id if self.tube is not None else "world"
        agents = {}
        for name, position in self.poses.items():
            values = self.statuses.get(name, {}).get("values", {})
            radius = float(values.get("safety_radius", 0.2))
            agents[name] = (position, radius, self.statuses.get(name, {}).get("state", ""))
        if agents:
            ns = self.stamp_ns()
            self.agents_channel.log(agents_scene(agents, frame, ns), log_time=ns)

    def destroy_node(self):
        self.server.stop()
        return super().destroy_node()


def main(args=None) -> int:
    return spin_node(lambda opts: FoxgloveBridge(), "vtube-foxglove", args,
                     "A live view of the vtube swarm on a Foxglove WebSocket server.")


if __name__ == "__main__":
    sys.exit(main())
