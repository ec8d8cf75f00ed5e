"""``vtube-agent``: one agent's controller as its own rclpy node (one process per agent).

Room: node. Callbacks decode messages into :class:`~vtube_agent.agent_core.AgentCore` with
their receive time and measured age; the control job computes and publishes; a 1 Hz job
publishes ``/diagnostics`` (one array a second per process, a status per agent). No maths
here.

Subscribes: the tube (latched), the own pose (``pose_topic``), the neighbours through the
chosen neighbour source (``vtube_agent.neighbours``: ``poses`` or ``topics``), the swarm
command ``/vtube/command`` (latched: ``go`` | ``hold``) and the operator's
``/vtube/heartbeat``.
Also the exit area (``/vtube/exit`` and ``/vtube/exit_slots``, latched), where it parks
after the finishing line (``on_arrival``). Publishes ``cmd_topic`` (``geometry_msgs/Twist``),
``/diagnostics`` and, once a ``land`` agent has parked, one ``std_msgs/Empty`` on
``land_topic`` (``/<name>/land``: remap it to the driver's, e.g. tello_ros's ``land``
service bridge or crazyswarm2's).

On simulated time (``use_sim_time:=true``) the process is in lockstep with the sim: its time
and the messages of each instant come from the sim's counted instants
(``sim_clock.LockstepClock``, ``/vtube/sim_instant``), its control instants are
``control_phase`` plus whole periods, its agents' own poses come in the sim's one message a
frame (``/vtube/bodies``, keyed by the order of ``/vtube/agent_names``), their commands of an
instant leave in one message stamped with it (``/vtube/sim_commands``, keyed by name; the
sim waits for it, ``vtube_sim.lockstep``), that message is sent again when the sim repeats
an instant already answered, and the flight starts at the go instant the
sim's instants carry: the agents forget what they saw before (``reset_flight``) and their
time counts from there, as the batch simulator's agents do from its time 0 (docs/clock.md).

Names: in a namespace (``vtube-agent --ros-args -r __ns:=/cf7``) the agent is ``cf7`` and its
own topics are relative, ``pose``, ``cmd_vel`` and ``land`` (``/cf7/pose``, ...); without one
it is its ``name`` (or its node name) and they are ``/<name>/pose``, ``/<name>/cmd_vel``,
``/<name>/land``, the same names. The swarm's topics stay absolute (``/vtube/...``).

Parameters, in this order: the node's own (:class:`AgentNodeParams`), what the agent is
told (:class:`~vtube_msgs_py.settings.AgentSettings`), the law's settings (the law named by
``law``), the neighbour source's settings (the source named by ``neighbours``).
"""

from __future__ import annotations

import math
import sys
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped, PoseArray, PoseStamped, Twist, TwistStamped
from std_msgs.msg import Empty, String
from trajectory_msgs.msg import MultiDOFJointTrajectory

from vtube_agent.agent_core import AgentCore
from vtube_agent.flight_log import FlightLog
from vtube_agent.hosting import AgentGroup, warm_up
from vtube_agent.laws import law_class
from vtube_agent.neighbours import NeighbourSource, source_class
from vtube_agent.stats import percentiles
from vtube_agent.status import WARN, Step
from vtube_msgs_py import qos
from vtube_msgs_py.cdr import (
    decode_pose_array,
    decode_pose_stamped,
    decode_string,
    encode_diagnostic_array,
    encode_named_velocities,
    encode_twist,
    encode_twist_stamped,
)
from vtube_msgs_py.conversions import messages_to_exit, polygon_to_tube
from vtube_msgs_py.node_support import TickingNode, declare_settings, freeze_heap, spin_node
from vtube_msgs_py.schedule import Grid, ns
from vtube_msgs_py.settings import AgentSettings, Settings, setting
from vtube_msgs_py.sim_clock import LockstepClock
from vtube_msgs_py.topics import (
    AGENT_NAMES_TOPIC,
    BODIES_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    EXIT_SLOTS_TOPIC,
    EXIT_TOPIC,
    GO,
    HEARTBEAT_TOPIC,
    SIM_COMMANDS_TOPIC,
    TUBE_TOPIC,
    cmd_topic,
    land_topic,
    pose_topic,
)
from vtube_msgs_py.tube import Tube, TubeError

#: How many latencies, compute times and guard interventions the diagnostics statistics
#: cover (the control periods are the agent's own, ``AgentCore.timing``).
STATS_WINDOW = 500
#: On simulated time, the commands of this many of a process's last instants are kept to
#: send again when the sim asks for one again (it may hand out several ahead).
RESENT = 16


@dataclass(frozen=True)
class AgentNodeParams(Settings):
    """The agent node's own parameters."""

    SECTION = "parameter"

    name: str = setting("", "agent name; default the node's namespace (-r __ns:=/cf7: cf7), "
                        "else the node name")
    safety_radius: float = setting(0.5, "r_s", "m", 1e-3, 100.0)
    avoidance_radius: float = setting(0.8, "r_a, > r_s", "m", 1e-3, 100.0)
    max_speed: float = setting(1.0, "v_m of this agent", "m/s", 1e-3, 100.0)
    law: str = setting("modified", "control law (modified, panel, vtube; cbf, orca with "
                       "vtube_baselines)")
    control_rate: float = setting(50.0, "control rate", "Hz", 1.0, 1000.0)
    control_phase: float = setting(0.0, "on simulated time: the process's control instants "
                                   "are go + control_phase + k / control_rate", "s", 0.0,
                                   1.0)
    cmd_stamped: bool = setting(False, "publish geometry_msgs/TwistStamped stamped with the "
                                "step's instant instead of Twist, in the tube's frame "
                                "(cmd_mode world) or body_frame_id (body); on simulated time "
                                "the host sends every command on /vtube/sim_commands")
    body_frame_id: str = setting("base_link", "cmd_mode body: the frame of a stamped "
                                 "command")
    pose_topic: str = setting("", "own pose topic, relative to the node's namespace or "
                              "absolute; default pose in a namespace, else /<name>/pose (e.g. "
                              "/vrpn_mocap/<body>/pose); on simulated time the own pose is "
                              "the agent's row of /vtube/bodies")
    cmd_topic: str = setting("", "command topic; default cmd_vel in a namespace, else "
                             "/<name>/cmd_vel; on simulated time /vtube/sim_commands")
    land_topic: str = setting("", "land request topic (std_msgs/Empty, on_arrival land); "
                              "default land in a namespace, else /<name>/land")
    tube_topic: str = setting(TUBE_TOPIC, "tube topic (PolygonStamped, latched)")
    neighbours: str = setting("poses", "where neighbours come from: poses (one PoseArray) | "
                              "topics (one PoseStamped topic per body)")
    flight_log: str = setting("", "write the agent's last steps (what it believed: own "
                              "estimate, guard horizon, smallest gap; its command) to this "
                              ".npz file when the node stops; empty: none")

    def check(self):
        if self.control_phase >= 1.0 / self.control_rate:
            raise ValueError(f"parameter control_phase: must be below 1 / control_rate = "
                             f"{1.0 / self.control_rate:g} s, got {self.control_phase:g}")
        if self.avoidance_radius <= self.safety_radius:
            raise ValueError(f"parameter avoidance_radius: {self.avoidance_radius:g} m must be "
                             f"greater than safety_radius {self.safety_radius:g} m")


class AgentNode(TickingNode):
    """One agent: callbacks cache poses and the tube; a fixed-rate job computes and
    publishes the command. On simulated time it is in lockstep with the sim.

    Alone (``vtube-agent``) it hosts itself: a group of one (``vtube_agent.hosting``) with
    its neighbour source and control job. ``hosted=True``: a container
    (``vtube-agent-container``) feeds one neighbour source to the group of all its agents
    and steps them in one job; the node keeps its parameters, own pose, tube, publishers
    and diagnostics."""

    lockstep = True  # on simulated time: the sim's counted instants (LockstepClock)

    def _own_topic(self, given: str, relative: str, default: str) -> str:
        """One of the agent's own topics, resolved: as given (relative to the node's
        namespace, or absolute); else ``relative`` in the node's namespace, or ``default``
        (``/<name>/...``) where it has none."""
        if given:
            return self.resolve_topic_name(given)
        return self.resolve_topic_name(relative) if self.get_namespace() != "/" else default

    def __init__(self, node_name: str = "vtube_agent", hosted: bool = False, **kwargs):
        super().__init__(node_name, **kwargs)
        p = declare_settings(self, AgentNodeParams)
        told = declare_settings(self, AgentSettings)
        #: On simulated time the start after go is the grid's and the poses' gate (as in
        #: the batch simulator), not the core's: its first instant at or after go +
        #: start_delay [ns, from go].
        self.start_ns = ns(told.start_delay)
        self.flying_from: int | None = None  # [ns, absolute] go + start_delay, once known
        if self.sim_clock is not None:
            told = replace(told, start_delay=0.0)
        law_settings = declare_settings(self, law_class(p.law).Settings)
        source = source_class(p.neighbours)
        source_settings = declare_settings(self, source.Settings)
        namespace = self.get_namespace()
        name = p.name or (namespace.rsplit("/", 1)[-1] if namespace != "/" else
                          self.get_name())
        self.pose_topic = self._own_topic(p.pose_topic, "pose", pose_topic(name))
        self.core = AgentCore(name, p.max_speed, p.safety_radius, p.avoidance_radius, told,
                              p.law, law_settings.as_dict(), 1.0 / p.control_rate,
                              own_key=self.pose_topic)
        self.agent_name = name
        self.params, self.source_class, self.source_settings = p, source, source_settings
        #: On simulated time the host sends its agents' commands in one message
        #: (``SIM_COMMANDS_TOPIC``): no command topic of its own.
        self.stamped = p.cmd_stamped
        self.cmd_pub = None if self.sim_clock is not None else self.create_publisher(
            TwistStamped if self.stamped else Twist,
            self._own_topic(p.cmd_topic, "cmd_vel", cmd_topic(name)), qos.CMD_QOS)
        self.go_announced = False  # simulated time: the sim said when go takes effect
        self.land_pub = self.create_publisher(Empty, self._own_topic(p.land_topic, "land",
                                                                     land_topic(name)),
                                              qos.CMD_QOS)
        self.latencies: deque[float] = deque(maxlen=STATS_WINDOW)
        self.compute: deque[float] = deque(maxlen=STATS_WINDOW)
        self.guarded: deque[float] = deque(maxlen=STATS_WINDOW)
        self.last_step: Step | None = None
        self.tube_error: str | None = None
        self.exit_error: str | None = None
        self.tube: Tube | None = None
        self.source: NeighbourSource | None = None  # its host's, on the hosting node
        self.exit_msgs = [None, None]  # the last /vtube/exit and /vtube/exit_slots
        self.flight_log = FlightLog(p.flight_log, name) if p.flight_log else None
        self.core.reports_gap = self.flight_log is not None
        if not hosted:
            host(self, [self])

    def publish_step(self, step: Step, now: float) -> None:
        """Publish a control step computed at ``now`` and keep its statistics (on
        simulated time the host publishes the commands of all its agents)."""
        if self.cmd_pub is not None:
            if self.stamped:
                frame = self.params.body_frame_id if self.core.settings.cmd_mode == "body" \
                    else self.core.frame_id or ""
                data = encode_twist_stamped(*divmod(self.stamp_ns(), 1_000_000_000), frame,
                                            step.output[0], step.output[1])
            else:
                data = encode_twist(step.output[0], step.output[1])
            self.cmd_pub.publish(data)
        sent = self.now()
        if self.sim_clock is None:
            self.core.sent(sent)  # the vehicle acts on it from now, not from the tick
        # (on simulated time a command acts from its instant: the sim waits for it)
        if step.land:
            self.land_pub.publish(Empty())
        self.compute.append(sent - now)
        if step.pose_age is not None:
            self.latencies.append(step.pose_age)
        self.guarded.append(step.guarded)
        self.last_step = step
        if self.flight_log is not None:
            self.flight_log.add(now, step)

    def destroy_node(self) -> None:
        """Write the flight log, if one was asked for, then destroy the node."""
        if self.flight_log is not None:
            try:
                self.flight_log.save()
            except OSError as exc:
                self.get_logger().error(f"flight_log: could not write "
                                        f"{self.flight_log.path}: {exc}")
            self.flight_log = None
        super().destroy_node()

    # ------------------------------------------------------------------ callbacks
    def _on_tube(self, msg: PolygonStamped) -> None:
        try:
            tube = polygon_to_tube(msg)
        except TubeError as exc:
            self.tube_error = f"rejected an invalid tube: {exc}"
            return
        self.tube_error = None
        self.tube = tube
        self._use_tube()

    def _on_exit(self, msg: PolygonStamped) -> None:
        self.exit_msgs[0] = msg
        self._use_tube()

    def _on_exit_slots(self, msg: PoseArray) -> None:
        self.exit_msgs[1] = msg
        self._use_tube()

    def _use_tube(self) -> None:
        """The tube with its exit area, once both parts of the exit area agree (an exit
        area this agent's radii do not fit is refused: none, and the reason reported)."""
        if self.tube is None:
            return
        exit_area, self.exit_error = None, None
        polygon, slots = self.exit_msgs
        if polygon is not None and slots is not None:
            try:
                exit_area = messages_to_exit(self.tube, polygon, slots,
                                             self.core.safety_radius,
                                             self.core.avoidance_radius)
            except TubeError as exc:
                self.exit_error = f"refused the exit area: {exc}"
        self.core.set_tube(self.tube, exit_area)  # refuses a tube too narrow, and says why

    def _on_command(self, data: bytes) -> None:
        now = self.now()
        try:
            command = decode_string(data).strip()
            self.core.on_command(command, now)
        except ValueError as exc:
            self.core.reject(f"swarm command: {exc}", now)
            return
        if self.sim_clock is not None and command == GO and not self.go_announced \
                and self.core.command_at == now:
            # On simulated time the flight starts at the go instant the sim's instants carry.
            self.core.command_at = math.inf

    # Poses arrive raw (CDR bytes) and are decoded with numpy: see vtube_msgs_py.cdr.
    def _on_own_pose(self, data: bytes) -> None:
        received = self.now()
        try:
            sec, nanosec, frame, position, yaw = decode_pose_stamped(data)
        except ValueError as exc:
            self.core.reject(f"own pose: {exc}", received)
            return
        self.core.on_own_pose(position, yaw, frame, self.age(sec, nanosec), received)

    def _on_body(self, sec: int, nanosec: int, frame: str, position) -> None:
        """On simulated time: this agent's row of the sim's frame of every body."""
        clock = self.sim_clock
        if self.flying_from is not None and clock is not None and \
                (clock.now_ns or 0) < self.flying_from:
            return  # before its start after go (as the batch's agents)
        self.core.on_own_pose(position, 0.0, frame, self.age(sec, nanosec), self.now())

    def diagnostic_status(self) -> tuple[int, str, str, str, dict]:
        """This agent's ``DiagnosticStatus`` as ``(level, name, message, hardware_id,
        values)`` (see ``cdr.encode_diagnostic_array``); its host publishes it once a
        second."""
        step = self.last_step
        level, message = (WARN, "starting") if step is None else (step.level, step.message)
        for error in (self.tube_error, self.exit_error):
            if error:
                level, message = max(level, WARN), f"{message}; {error}"
        period = _ms(self.core.timing.periods, (50, 99, 100))
        latency = _ms(self.latencies, (50, 99))
        values = {
            "state": step.state if step else "starting",
            "reason": step.reason.name.lower() if step else "starting",
            "pose_topic": self.pose_topic,
            "safety_radius": self.core.safety_radius,
            "quadrangle": step.quadrangle if step else 0,
            "on_arrival": self.core.flight.on_arrival if self.core.flight else "unknown",
            "slot": "" if step is None or step.slot is None else
            f"{step.slot[0]:.3f}, {step.slot[1]:.3f}",
            "neighbours": step.neighbours if step else 0,
            "rejected_inputs": self.core.rejected,
            "control_period_median_ms": period[0],
            "control_period_p99_ms": period[1],
            "control_period_max_ms": period[2],
            "stamp_to_command_median_ms": latency[0],
            "stamp_to_command_p99_ms": latency[1],
            "measured_pose_age_ms": f"{self.core.last_age * 1e3:.3f}",
            "compute_median_ms": _ms(self.compute, (50,))[0],
            "guard_horizon_ms": f"{self.core.guard_horizon * 1e3:.1f}",
            "guard_active_percent": f"{100.0 * np.mean(np.array(self.guarded) > 1e-9):.1f}"
            if self.guarded else "nan",
        }
        return level, f"vtube_agent: {self.agent_name}", message, self.agent_name, values


def host(node: AgentNode, nodes: list[AgentNode]) -> AgentGroup:
    """Host ``nodes`` in one group, driven by ``node``: one neighbour source for all, one
    subscription to each of the swarm's topics (tube, exit area, command, heartbeat), all on
    ``node``, each agent's own pose, and one control job that steps them together and
    publishes each one's command.
    The kernels are compiled (or loaded) first, before any command is sent: a first call
    mid-flight would stall the loop for seconds.

    Raises:
        ValueError: the nodes differ in what they must share (control rate, tube topic,
            neighbour source and its settings), naming the agent and the value.
    """
    first = nodes[0]
    for other in nodes[1:]:
        for what, mine, theirs in (
                ("control_rate", first.params.control_rate, other.params.control_rate),
                ("tube_topic", first.params.tube_topic, other.params.tube_topic),
                ("neighbours", first.params.neighbours, other.params.neighbours),
                ("neighbour source settings", first.source_settings,
                 other.source_settings)):
            if mine != theirs:
                raise ValueError(f"parameter {what}: agents of one process must share it: "
                                 f"{other.agent_name} has {theirs!r}, {first.agent_name} "
                                 f"{mine!r}")
    group = AgentGroup([n.core for n in nodes])

    def each(handler):
        return lambda msg: [handler(n, msg) for n in nodes]

    # The swarm's latched topics and the heartbeat: one subscription each for the host.
    node.subscribe(PolygonStamped, first.params.tube_topic, each(AgentNode._on_tube),
                   qos.TUBE_QOS)
    node.subscribe(PolygonStamped, EXIT_TOPIC, each(AgentNode._on_exit), qos.TUBE_QOS)
    node.subscribe(PoseArray, EXIT_SLOTS_TOPIC, each(AgentNode._on_exit_slots),
                   qos.TUBE_QOS)
    node.subscribe(String, COMMAND_TOPIC, each(AgentNode._on_command), qos.LATCHED_QOS,
                   raw=True)
    def on_heartbeat(data) -> None:
        for n in nodes:
            n.core.on_heartbeat(node.now())

    node.subscribe(String, HEARTBEAT_TOPIC, on_heartbeat, qos.HEARTBEAT_QOS, raw=True)
    # Own poses after the tube: a pose taken before the tube's frame is known is believed.
    if node.sim_clock is None:
        for n in nodes:
            n.subscribe(PoseStamped, n.pose_topic, n._on_own_pose, qos.OWN_POSE_QOS, raw=True)
    else:
        _bodies(node, nodes)
    own = first.pose_topic if len(nodes) == 1 else None  # alone: never its own topic
    node.source = first.source_class(node, group, first.source_settings, own)
    rate = first.params.control_rate
    # One /diagnostics array a second for the host, a status per agent: one publisher and
    # one message, not one per agent (each an endpoint to discover and a message built).
    diag_pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, qos.DIAGNOSTICS_QOS)

    def report(now: float) -> None:
        sec, nanosec = divmod(node.get_clock().now().nanoseconds, 10**9)
        diag_pub.publish(encode_diagnostic_array(sec, nanosec, "",
                                                 [n.diagnostic_status() for n in nodes]))

    node.every(1.0, report)

    def control(now: float) -> None:
        for n, step in zip(nodes, group.step(now), strict=True):
            n.publish_step(step, now)

    def warm(now: float) -> None:
        warm_up(first.params.law, first.core.law_settings.as_dict())
        freeze_heap()  # the compiled kernels too
        if node.sim_clock is None:
            node.every(1.0 / rate, control)
        else:
            _lockstep(node, nodes, group, rate, first.params.control_phase)

    node.once(0.0, warm)
    return group


def _lockstep(node: AgentNode, nodes: list[AgentNode], group: AgentGroup, rate: float,
              phase: float) -> None:
    """On simulated time: the control job at ``phase`` plus whole periods; each instant's
    commands sent again when the sim repeats an instant they answer; once the sim's
    instants say when go takes effect, the agents wait for it, and at it every agent's
    flight starts (``reset_flight``), "now" counts from it (``SimClock.set_origin``) and the
    instants too; each agent steps from its first instant at or after its
    ``start_delay``."""
    clock = node.sim_clock
    if not isinstance(clock, LockstepClock):
        raise RuntimeError(f"{node.get_name()}: on simulated time without the sim's instants")
    started: list[int] = []
    commands_pub = node.create_publisher(MultiDOFJointTrajectory, SIM_COMMANDS_TOPIC,
                                         qos.SIM_COMMANDS_QOS)
    sent: dict[int, bytes] = {}  # instant [ns] -> its commands, the last few

    def step(now: float) -> None:
        which = [k for k, n in enumerate(nodes)
                 if n.flying_from is None or (clock.now_ns or 0) >= n.flying_from]
        if not which:
            return
        steps = group.step(now, which)
        for k, result in zip(which, steps, strict=True):
            nodes[k].publish_step(result, now)
        t_ns = node.stamp_ns()
        data = encode_named_velocities(
            *divmod(t_ns, 1_000_000_000), nodes[0].core.frame_id or "",
            [nodes[k].agent_name for k in which], [result.output for result in steps])
        commands_pub.publish(data)
        sent[t_ns] = data
        if len(sent) > RESENT:
            del sent[min(sent)]

    job = node.every(1.0 / rate, step, grid=Grid.of(rate, phase))

    def on_instant(t_ns: int) -> None:
        go_ns = clock.go_ns
        if go_ns and not started:
            for n in nodes:
                if not n.go_announced:
                    n.core.command, n.go_announced = GO, True
                    n.core.command_at = clock.seconds(go_ns)
            if t_ns >= go_ns:
                started.append(go_ns)
                group.reset_flight()
                clock.set_origin(go_ns)
                node.regrid(job, Grid.of(rate, phase, go_ns))
                for n in nodes:
                    n.core.command_at = 0.0
                    n.flying_from = go_ns + n.start_ns
        if t_ns in sent:  # the sim asks again for an instant answered
            commands_pub.publish(sent[t_ns])

    clock.listeners.append(on_instant)


def _bodies(node: AgentNode, nodes: list[AgentNode]) -> None:
    """On simulated time: each agent's own pose from the sim's frame of every body
    (``BODIES_TOPIC``, in the order of the latched ``AGENT_NAMES_TOPIC``), one decode a
    frame for the host; a body the frame does not see (NaN) brings its agent nothing."""
    rows: list = []  # (row in the frame, node), once the names are known

    def on_names(data: bytes) -> None:
        names = decode_string(data).split(",")
        index = {name: i for i, name in enumerate(names)}
        rows[:] = [(index[n.agent_name], n) for n in nodes if n.agent_name in index]
        for n in nodes:
            if n.agent_name not in index:
                n.core.reject(f"the sim has no body {n.agent_name!r} (it has "
                              f"{', '.join(names)})", node.now())

    def on_frame(data: bytes) -> None:
        try:
            sec, nanosec, frame, positions = decode_pose_array(data)
        except ValueError as exc:
            for n in nodes:
                n.core.reject(f"own pose: {exc}", node.now())
            return
        for i, n in rows:
            if i < len(positions) and not math.isnan(positions[i, 0]):
                n._on_body(sec, nanosec, frame, positions[i])

    node.subscribe(String, AGENT_NAMES_TOPIC, on_names, qos.LATCHED_QOS, raw=True)
    node.subscribe(PoseArray, BODIES_TOPIC, on_frame, qos.SIM_POSE_QOS, raw=True)


def _ms(values, qs) -> list[str]:
    """Percentiles ``qs`` of ``values`` [s] in ms, as text ("nan" for none)."""
    return [f"{v * 1e3:.3f}" for v in percentiles(values, qs)] if values else ["nan"] * len(qs)


def main(args=None) -> int:
    return spin_node(lambda opts: AgentNode(), "vtube-agent", args,
                     "One agent of the vtube swarm: the paper's distributed controller.",
                     errors=(ValueError, TubeError))


if __name__ == "__main__":
    sys.exit(main())
