"""``vtube-agent``: one agent's controller as its own rclpy node (one process per agent).

Room: node. Callbacks decode messages into :class:`~vtube_agent.agent_core.AgentCore` with
their receive time; the control timer computes and publishes; a 1 Hz timer publishes
``/diagnostics``. No maths here.

Subscribes: ``/vtube/tube`` (latched), the own pose (``pose_topic``), and neighbours either
from ``/vtube/poses`` (``neighbours: poses``) or from every ``PoseStamped`` topic matching
``neighbour_pattern`` (``neighbours: topics``, found by discovery). Publishes
``cmd_topic`` (``geometry_msgs/Twist``) and ``/diagnostics``.
"""

from __future__ import annotations

import fnmatch
import math
import sys
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped, PoseArray, PoseStamped, Twist

from vtube_agent.agent_core import CMD_MODES, WARN, AgentConfig, AgentCore
from vtube_agent.controller import LAWS, ControllerParams
from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_pose_array, decode_pose_stamped
from vtube_msgs_py.conversions import diagnostics, polygon_to_tube, velocity_to_twist
from vtube_msgs_py.node_support import Param, TickingNode, declare, spin_node
from vtube_msgs_py.tube import TubeError

NEIGHBOUR_MODES = ("poses", "topics")
BIG = 1e9

PARAMS = [
    Param("name", "", "agent name; default the node name; gives /<name>/pose, /<name>/cmd_vel"),
    Param("safety_radius", 0.5, "r_s [m]", 1e-3, 100.0),
    Param("avoidance_radius", 0.8, "r_a [m], > r_s", 1e-3, 100.0),
    Param("max_speed", 1.0, "v_m of this agent [m/s]", 1e-3, 100.0),
    Param("law", "modified", "control law: modified (eq. controller2) | panel (controller1)"),
    Param("k1", 1.0, "line gain of the panel law [1/s]", 1e-9, BIG),
    Param("k2", 1.0, "agent avoidance gain", 1e-9, BIG),
    Param("k3", 1.0, "tube keeping gain", 1e-9, BIG),
    Param("eps_m", 1e-6, "eps_m of V_m", 1e-12, 1.0),
    Param("eps_s", 1e-6, "eps_s of s()", 1e-12, 0.49),
    Param("eps_t", 1e-6, "eps_t of V_t", 1e-12, 1.0),
    Param("eps_0", 0.0, "arrival tolerance [m]", 0.0, 100.0),
    Param("panel_extension", 1e6, "panel law: leg extension behind each trapezoid [m]",
          1e-3, 1e9),
    Param("control_rate", 50.0, "control timer rate [Hz]", 1.0, 1000.0),
    Param("pose_timeout", 0.5, "own pose older than this: hover [s]", 1e-3, 60.0),
    Param("neighbour_timeout", 0.5, "neighbour poses older than this are dropped [s]",
          1e-3, 60.0),
    Param("pose_topic", "", "own pose topic; default /<name>/pose (e.g. /vrpn_mocap/<body>/pose)"),
    Param("cmd_topic", "", "command topic; default /<name>/cmd_vel"),
    Param("tube_topic", qos.TUBE_TOPIC, "tube topic (PolygonStamped, latched)"),
    Param("neighbours", "poses", "where neighbours come from: poses (one PoseArray) | topics"),
    Param("poses_topic", qos.POSES_TOPIC, "aggregated PoseArray of every agent"),
    Param("neighbour_pattern", "/*/pose", "topics mode: glob of neighbour PoseStamped topics"),
    Param("discovery_period", 1.0, "topics mode: how often to look for new topics [s]",
          0.05, 60.0),
    Param("cmd_mode", "world", "world: tube-frame m/s | body: body frame by the pose's yaw, "
          "times body_scale, clipped to [-1, 1] (tello_ros)"),
    Param("body_scale", 1.0, "body mode: scale [1/(m/s)]", 1e-6, 1e6),
    Param("exit_distance", math.inf, "after arrival hover this far past the finishing line [m]",
          0.0, math.inf),
]

#: How many control periods and latencies the diagnostics statistics cover.
STATS_WINDOW = 500


class AgentNode(TickingNode):
    """One agent: callbacks cache poses and the tube; a fixed-rate job computes and
    publishes the command."""

    def __init__(self, node_name: str = "vtube_agent", **kwargs):
        super().__init__(node_name, **kwargs)
        p = declare(self, PARAMS)
        name = p["name"] or self.get_name()
        for key, allowed in (("law", LAWS), ("neighbours", NEIGHBOUR_MODES),
                             ("cmd_mode", CMD_MODES)):
            if p[key] not in allowed:
                raise ValueError(f"parameter {key}: must be one of {allowed}, got {p[key]!r}")
        self.core = AgentCore(
            AgentConfig(name=name, max_speed=p["max_speed"], pose_timeout=p["pose_timeout"],
                        neighbour_timeout=p["neighbour_timeout"], cmd_mode=p["cmd_mode"],
                        body_scale=p["body_scale"], exit_distance=p["exit_distance"]),
            ControllerParams(**{k: p[k] for k in (
                "safety_radius", "avoidance_radius", "k1", "k2", "k3", "eps_m", "eps_s", "eps_t",
                "eps_0", "law", "panel_extension")}))
        self.agent_name = name
        self.pose_topic = p["pose_topic"] or qos.pose_topic(name)
        self.neighbour_pattern = p["neighbour_pattern"]
        self.cmd_pub = self.create_publisher(Twist, p["cmd_topic"] or qos.cmd_topic(name),
                                             qos.CMD_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS_TOPIC,
                                              qos.DIAGNOSTICS_QOS)
        self.subscribe(PolygonStamped, p["tube_topic"], self._on_tube, qos.TUBE_QOS)
        self.subscribe(PoseStamped, self.pose_topic, self._on_own_pose, qos.POSE_QOS,
                                 raw=True)
        self.neighbour_subs = {}
        if p["neighbours"] == "poses":
            self.subscribe(PoseArray, p["poses_topic"], self._on_pose_array,
                                     qos.POSE_QOS, raw=True)
        else:
            self.every(p["discovery_period"], self._discover)
        self.periods = deque(maxlen=STATS_WINDOW)
        self.latencies = deque(maxlen=STATS_WINDOW)
        self.compute = deque(maxlen=STATS_WINDOW)
        self.last_tick = None
        self.last_step = None
        self.tube_error = None
        self.every(1.0 / p["control_rate"], self._on_control)
        self.every(1.0, self._publish_diagnostics)

    # ------------------------------------------------------------------ callbacks
    def _on_tube(self, msg: PolygonStamped) -> None:
        try:
            self.core.set_tube(polygon_to_tube(msg))
            self.tube_error = None
        except TubeError as exc:
            self.tube_error = str(exc)

    # Poses arrive raw (CDR bytes) and are decoded with numpy: see vtube_msgs_py.cdr.
    def _decode_pose(self, data: bytes, what: str, now: float):
        try:
            return decode_pose_stamped(data)
        except ValueError as exc:
            self.core.reject(f"{what}: {exc}", now)
            return None

    def _on_own_pose(self, data: bytes) -> None:
        now = time.monotonic()
        if (pose := self._decode_pose(data, "own pose", now)) is not None:
            sec, nanosec, frame, position, yaw = pose
            self.core.on_own_pose(position, yaw, frame, sec + 1e-9 * nanosec, now)

    def _on_pose_array(self, data: bytes) -> None:
        now = time.monotonic()
        try:
            _, _, frame, positions = decode_pose_array(data)
        except ValueError as exc:
            self.core.reject(f"pose array: {exc}", now)
            return
        self.core.on_pose_array(positions, frame, now)

    def _on_neighbour_pose(self, key: str, data: bytes) -> None:
        now = time.monotonic()
        if (pose := self._decode_pose(data, key, now)) is not None:
            self.core.on_neighbour_pose(key, pose[3], pose[2], now)

    def _discover(self, now: float) -> None:
        for topic, types in self.get_topic_names_and_types():
            if (topic in self.neighbour_subs or topic == self.pose_topic
                    or "geometry_msgs/msg/PoseStamped" not in types
                    or not fnmatch.fnmatchcase(topic, self.neighbour_pattern)):
                continue
            self.neighbour_subs[topic] = self.subscribe(
                PoseStamped, topic, lambda data, key=topic: self._on_neighbour_pose(key, data),
                qos.POSE_QOS, raw=True)

    def _on_control(self, now: float) -> None:
        if self.last_tick is not None:
            self.periods.append(now - self.last_tick)
        self.last_tick = now
        step = self.core.step(now)
        self.cmd_pub.publish(velocity_to_twist(step.output))
        self.compute.append(time.monotonic() - now)
        if step.pose_stamp is not None:
            self.latencies.append(time.time() - step.pose_stamp)
        self.last_step = step

    def _publish_diagnostics(self, now: float) -> None:
        step = self.last_step
        level, message = (WARN, "starting") if step is None else (step.level, step.message)
        if self.tube_error:
            level, message = max(level, WARN), f"{message}; rejected tube: {self.tube_error}"
        values = {
            "quadrangle": step.quadrangle if step else 0,
            "neighbours": step.neighbours if step else 0,
            "rejected_inputs": self.core.rejected,
            "control_period_median_ms": _ms(self.periods, 50),
            "control_period_p99_ms": _ms(self.periods, 99),
            "stamp_to_command_median_ms": _ms(self.latencies, 50),
            "stamp_to_command_p99_ms": _ms(self.latencies, 99),
            "compute_median_ms": _ms(self.compute, 50),
        }
        self.diag_pub.publish(diagnostics(self.get_clock().now().to_msg(),
                                          f"vtube_agent: {self.agent_name}", self.agent_name,
                                          level, message, values))


def _ms(values, percentile: float) -> str:
    return f"{np.percentile(values, percentile) * 1e3:.3f}" if values else "nan"


def main(args=None) -> int:
    return spin_node(lambda opts: AgentNode(), "vtube-agent", args,
                     "One agent of the vtube swarm: the paper's distributed controller.",
                     errors=(ValueError, TubeError))


if __name__ == "__main__":
    sys.exit(main())
