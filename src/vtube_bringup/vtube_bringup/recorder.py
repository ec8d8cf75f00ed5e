"""``vtube-record``: writes vtube's topics, serialized as received, into a rosbag2 (MCAP).

Room: node and I/O. Subscribes (raw, no deserialisation) to the tube, the markers, the
aggregated poses, the ground truth and its names, the swarm command and heartbeat,
``/diagnostics``, ``/<name>/pose`` and ``/<name>/cmd_vel`` of the named agents (on simulated
time the sim's ``/vtube/bodies`` and the processes' ``/vtube/sim_commands`` in their place),
and every other topic that discovery finds matching ``patterns``. Each message is written with its
receive time. Every ``flush_period`` the MCAP chunk being filled is closed and synced, so a
crash of this process (SIGKILL, out of memory, power) loses at most that much; on SIGINT or
SIGTERM the bag is closed, so it is complete. A full disk stops the recording with an
error on ``/diagnostics``; what was written stays readable (``vtube-bag recover``).
"""

from __future__ import annotations

import fnmatch
import importlib
import sys
from dataclasses import dataclass
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy

from vtube_analysis.bag import BagError, BagWriter, qos_metadata
from vtube_msgs_py import qos
from vtube_msgs_py.conversions import diagnostics
from vtube_msgs_py.node_support import TickingNode, declare_settings, spin_node
from vtube_msgs_py.settings import Settings, setting
from vtube_msgs_py.topics import (
    AGENT_NAMES_TOPIC,
    BODIES_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    EXIT_SLOTS_TOPIC,
    EXIT_TOPIC,
    GO_TIME_TOPIC,
    GROUND_TRUTH_TOPIC,
    HEARTBEAT_TOPIC,
    MARKERS_TOPIC,
    POSES_TOPIC,
    SIM_COMMANDS_TOPIC,
    SIM_INSTANT_TOPIC,
    SIM_TOPICS_TOPIC,
    TUBE_TOPIC,
    cmd_topic,
    pose_topic,
)

#: The agents' pose topics: recorded when discovery finds them, unless ``agent_poses`` is
#: false.
AGENT_POSES = "/*/pose"


@dataclass(frozen=True)
class RecorderParams(Settings):
    SECTION = "parameter"

    out: str = setting("", "bag directory to create (must not exist)")
    agents: tuple = setting((), "agent names whose pose and cmd_vel topics are recorded from "
                            "the start")
    patterns: tuple = setting((AGENT_POSES, "/*/cmd_vel", "/*/land", "/vtube/*", "/diagnostics"),
                              "globs of further topics to record when discovery finds them")
    agent_poses: bool = setting(True, "record each agent's /<name>/pose, on simulated time "
                                "/vtube/bodies (false: in a sim run the ground truth and "
                                "/vtube/poses hold the flight)")
    cmd_stamped: bool = setting(False, "the agents' cmd_vel are geometry_msgs/TwistStamped")
    discovery_period: float = setting(0.5, "how often to look for new topics", "s", 0.05, 60.0)
    flush_period: float = setting(1.0, "how often the bag is written through to disk: a crash "
                                  "loses at most this much", "s", 0.05, 60.0)


#: How often pending messages are written [Hz]; queues are deep enough for several periods
#: (and each turn tries every subscription, 130 of them at 60 agents, messages or not).
DRAIN_RATE = 25.0
#: Queue depth of recorded best-effort pose topics (120 Hz mocap: 0.4 s).
RECORD_DEPTH = 50

KNOWN = {
    TUBE_TOPIC: "geometry_msgs/msg/PolygonStamped",
    EXIT_TOPIC: "geometry_msgs/msg/PolygonStamped",
    EXIT_SLOTS_TOPIC: "geometry_msgs/msg/PoseArray",
    MARKERS_TOPIC: "visualization_msgs/msg/MarkerArray",
    POSES_TOPIC: "geometry_msgs/msg/PoseArray",
    GROUND_TRUTH_TOPIC: "geometry_msgs/msg/PoseArray",
    AGENT_NAMES_TOPIC: "std_msgs/msg/String",
    COMMAND_TOPIC: "std_msgs/msg/String",
    HEARTBEAT_TOPIC: "std_msgs/msg/String",
    DIAGNOSTICS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
    GO_TIME_TOPIC: "rosgraph_msgs/msg/Clock",
}
#: Latched topics: subscribed transient-local and recorded as such.
LATCHED = {TUBE_TOPIC: qos.TUBE_QOS, EXIT_TOPIC: qos.TUBE_QOS, EXIT_SLOTS_TOPIC: qos.TUBE_QOS,
           MARKERS_TOPIC: qos.MARKERS_QOS,
           AGENT_NAMES_TOPIC: qos.LATCHED_QOS, COMMAND_TOPIC: qos.LATCHED_QOS,
           GO_TIME_TOPIC: qos.LATCHED_QOS, SIM_TOPICS_TOPIC: qos.LATCHED_QOS}
#: Topics never recorded: the sim's lockstep instants (every instant, a count per agent;
#: the bag's stamps and /vtube/go_time hold the run's time).
NOT_RECORDED = (SIM_INSTANT_TOPIC,)


def get_message(msgtype: str):
    """The rclpy message class of ``pkg/msg/Type``."""
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _profiles(topic: str):
    """(subscription QoS, QoS recorded in the bag) for a topic."""
    if topic in LATCHED:
        return LATCHED[topic], qos_metadata(latched=True)
    if topic == HEARTBEAT_TOPIC:  # best effort, as the operator publishes it
        return (QoSProfile(depth=RECORD_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT),
                qos_metadata(latched=False, reliable=False, depth=1))
    if topic.endswith("/pose") or topic in (POSES_TOPIC, GROUND_TRUTH_TOPIC, BODIES_TOPIC):
        return (QoSProfile(depth=RECORD_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT),
                qos_metadata(latched=False, reliable=False, depth=5))
    return QoSProfile(depth=RECORD_DEPTH), qos_metadata(latched=False)


class Recorder(TickingNode):
    """Records raw messages to an MCAP rosbag2."""

    sim_turn_period = 0.01  # [s, wall] on simulated time: see TickingNode

    def __init__(self, **kwargs):
        super().__init__("vtube_recorder", **kwargs)
        p = declare_settings(self, RecorderParams)
        if not p.out:
            raise ValueError("parameter out: must name the bag directory to create")
        self.patterns = [x for x in p.patterns if x]
        self.agent_poses = p.agent_poses
        self.bag = BagWriter(Path(p.out))
        self.bag.open()
        self.subs = {}
        self.counts = {}
        topics = dict(KNOWN)
        if self.sim_clock is not None:  # the sim's one message a frame and a process's
            topics[SIM_COMMANDS_TOPIC] = "trajectory_msgs/msg/MultiDOFJointTrajectory"
            if p.agent_poses:
                topics[BODIES_TOPIC] = "geometry_msgs/msg/PoseArray"
        else:
            for name in filter(None, p.agents):
                if p.agent_poses:
                    topics[pose_topic(name)] = "geometry_msgs/msg/PoseStamped"
                topics[cmd_topic(name)] = "geometry_msgs/msg/TwistStamped" if p.cmd_stamped \
                    else "geometry_msgs/msg/Twist"
        for topic, msgtype in topics.items():
            self._record(topic, msgtype)
        self.every(p.discovery_period, self._discover)
        # Callbacks are drained at this rate; messages wait in their DDS queues meanwhile.
        self.every(1.0 / DRAIN_RATE, lambda now: None)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                              qos.DIAGNOSTICS_QOS)
        self.failure = None  # why recording stopped (a full disk)
        self.path = Path(p.out)
        self.every(p.flush_period, lambda now: self._guarded(lambda: self.bag.flush()))
        self.every(1.0, self._publish_diagnostics)

    def _guarded(self, write) -> None:
        """Run a bag write; on a write error (a full disk) stop recording, say so, and keep
        what is on disk readable (``vtube-bag recover``)."""
        if self.bag is None:
            return
        try:
            write()
        except OSError as exc:
            self._stop(exc)

    def _stop(self, exc: OSError) -> None:
        self.failure = (f"recording stopped: cannot write {self.path}: {exc.strerror}; "
                        f"what was written until now is readable with vtube-bag recover")
        self.get_logger().error(self.failure)
        self.bag = None  # nothing more is written, and close() is not attempted

    def _publish_diagnostics(self, now: float) -> None:
        """What is being recorded: the launcher waits for the ground truth and the tube
        before it says go, so that a run stopped at any moment after go has both."""
        values = {"topics": len(self.counts), "messages": sum(self.counts.values()),
                  "ground_truth_messages": self.counts.get(GROUND_TRUTH_TOPIC, 0),
                  "poses_messages": self.counts.get(POSES_TOPIC, 0),
                  "tube_messages": self.counts.get(TUBE_TOPIC, 0)}
        level, message = (2, self.failure) if self.failure else \
            (0, f"recording {values['topics']} topics")
        self.diag_pub.publish(diagnostics(self.get_clock().now().to_msg(), "vtube_recorder",
                                          "recorder", level, message, values))

    def _record(self, topic: str, msgtype: str) -> None:
        sub_qos, bag_qos = _profiles(topic)
        self._guarded(lambda: self.bag.add_topic(topic, msgtype, bag_qos))
        self.counts[topic] = 0
        self.subs[topic] = self.subscribe(
            get_message(msgtype), topic, lambda data, t=topic: self._write(t, data), sub_qos,
            raw=True)

    def _write(self, topic: str, data: bytes) -> None:
        # Once per message (10 000 a second at 60 agents): no closure, no wrapper.
        if self.bag is not None:
            try:  # stamped by the node's clock (system or simulated time): 0.1 us, not 3.6 us
                self.bag.write_raw(topic, self.stamp_ns(), data)
            except OSError as exc:
                self._stop(exc)
        self.counts[topic] += 1

    def _discover(self, now: float) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or len(types) != 1 or topic in NOT_RECORDED:
                continue
            if not self.agent_poses and (topic == BODIES_TOPIC or
                                         fnmatch.fnmatchcase(topic, AGENT_POSES)):
                continue
            if any(fnmatch.fnmatchcase(topic, pat) for pat in self.patterns):
                self._record(topic, types[0])

    def destroy_node(self):
        # What the middleware has received is recorded: the last moments of a run may still
        # wait in the queues of a loaded machine when the recorder is told to stop.
        self.take_all()
        if self.sim_clock is not None:
            self.sim_clock.flush()
        self._guarded(self.bag.close if self.bag is not None else lambda: None)
        self.bag = None
        return super().destroy_node()


def main(args=None) -> int:
    return spin_node(lambda opts: Recorder(), "vtube-record", args,
                     "Record vtube's topics into a rosbag2 (MCAP) that ros2 bag reads.",
                     errors=(ValueError, OSError, BagError))


if __name__ == "__main__":
    sys.exit(main())
