"""``vtube-sim``: stands in for the drones and the motion capture system.

Room: node. Subscribes every ``/<name>/cmd_vel``. A job at ``mocap_rate`` first advances
the vehicles (``vtube_sim.vehicle``, the same model as the batch simulator's) to now, in
steps of at most ``1 / physics_rate``, each command acting from when it arrived (every one
kept while the loop is held up, ``qos.SIM_CMD_QOS``; an agent whose command is older than
``cmd_timeout`` gets zero, like a drone's offboard failsafe); then it captures a
frame through the motion capture model (``vtube_sim.mocap``: noise, dropout, latency) and
publishes every frame that has arrived: each visible ``/<name>/pose`` (``PoseStamped``,
sensor-data QoS, stamped with the capture time) and the aggregated ``/vtube/poses``
(``PoseArray`` of the visible bodies, no IDs). It also publishes the truth,
``/vtube/ground_truth`` (every body, in the order of the latched ``/vtube/agent_names``), so
that a run is judged on where the agents really were. The physics step never publishes.

The loop (``mocap_rate``, ``latency``, ``stamp_delay``, ``noise_std``, ``dropout``,
``response_time``, ``command_latency``, ``seed``) defaults to the scenario file's ``sim``
section; parameters override it.

Two clocks (``clock``):

* ``wall``: the vehicles follow the wall clock, as in a lab; each command acts from when it
  arrived. An agent that has commanded and then goes silent for ``SILENT_AFTER`` is named
  at once, in one line and on ``/diagnostics`` (``silent``), and again when it is back.
* ``sim``: the sim owns simulated time. Its world (``vtube_sim.lockstep``) steps from one
  instant to the next; at each it publishes the frames that arrive, then the instant and
  ``/clock``. Its vehicles never pass a command's instant until that command (stamped with
  its instant) has arrived, and it hands out an instant ahead of them only where every frame
  the instant delivers has been captured, so the flight does not depend on how fast anyone
  computes, and processes compute at once where the latencies allow. On this clock the
  agents' own poses are one message a frame, ``/vtube/bodies`` (every body, NaN where the
  frame does not see it), and each agent process sends its agents' commands of an instant
  in one message, ``/vtube/sim_commands``, instead of a topic per agent each way: at 100
  agents those topics were most of the messages the machine moved. An agent silent for
  ``lockstep_timeout`` (``startup_timeout`` before its first command) is declared dead in
  one line and on ``/diagnostics``; its vehicle then acts as its failsafe says
  (``cmd_timeout``) and the run goes on. ``real_time_factor`` paces
  simulated time against the wall (0: as fast as the agents answer). When the sim sees go
  it announces on ``/vtube/go_time`` (latched) the instant it takes effect.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String, UInt64MultiArray
from trajectory_msgs.msg import MultiDOFJointTrajectory

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import (
    decode_named_velocities,
    decode_string,
    decode_twist,
    decode_twist_stamped,
    encode_clock,
    encode_pose_array,
    encode_pose_stamped,
    encode_string,
    encode_uint64_array,
)
from vtube_msgs_py.conversions import diagnostics
from vtube_msgs_py.node_support import (
    Arrival,
    TickingNode,
    declare_settings,
    spin_node,
    turn_executor,
    wait_for_messages,
)
from vtube_msgs_py.scenario import ScenarioError, load_scenario
from vtube_msgs_py.schedule import NEVER, ns
from vtube_msgs_py.settings import LoopSettings, Settings, setting
from vtube_msgs_py.topics import (
    AGENT_NAMES_TOPIC,
    BODIES_TOPIC,
    CLOCK_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    GO,
    GO_TIME_TOPIC,
    GROUND_TRUTH_TOPIC,
    POSES_TOPIC,
    SIM_COMMANDS_TOPIC,
    SIM_INSTANT_TOPIC,
    SIM_TOPICS_TOPIC,
    cmd_topic,
    pose_topic,
)
from vtube_sim.faults import Links
from vtube_sim.lockstep import LockstepWorld, Waits
from vtube_sim.mocap import make_mocap
from vtube_sim.vehicle import VehicleState, make_vehicle

#: Motion capture rate when neither the scenario nor a parameter sets one [Hz].
DEFAULT_MOCAP_RATE = 120.0
#: Keys of the scenario's sim section that only the batch simulator or the launcher use.
BATCH_ONLY = ("dt", "duration", "control_rate", "start_spread", "agents_per_process",
              "stall_every", "stall_length", "link_burst_share", "link_burst", "cmd_timeout")
#: A command that arrives less than this after the previous one acts with it [s]: an agent
#: container sends its agents' commands in one burst, and a physics step for each cost the
#: sim a step per agent and period (0.1 ms at 1 m/s is 0.1 mm).
COMMAND_MERGE = 1e-4
#: On the sim clock, while it waits for a command the sim publishes its instant again this
#: often [s, wall]: a command lost on the way (or sent before the sim had matched) is sent
#: again by its agent when it sees an instant it has answered.
CLOCK_REPEAT = 0.1
#: The longest the sim sleeps at once on the sim clock [s, wall] (it notices a shutdown).
LOCKSTEP_WAIT = 0.05
#: On the wall clock an agent that has commanded and then sends nothing this long is
#: named silent at once, in one line and on /diagnostics (at least twice ``cmd_timeout``)
#: [s].
SILENT_AFTER = 1.0


@dataclass(frozen=True)
class SimParams(Settings):
    """``vtube-sim`` parameters besides the loop."""

    SECTION = "sim"

    scenario_file: str = setting("", "scenario YAML: agent names, initial positions, tube "
                                 "frame, and the loop")
    physics_rate: float = setting(500.0, "largest integration step is 1 / physics_rate", "Hz",
                                  1.0, 1e4)
    cmd_timeout: float = setting(0.2, "commands older than this count as zero", "s", 0.0,
                                 60.0, low_open=True)
    clock: str = setting("wall", "wall: the vehicles follow the wall clock | sim: the sim "
                         "owns simulated time, publishes /clock and steps in lockstep with "
                         "the agents", choices=("wall", "sim"))
    real_time_factor: float = setting(1.0, "clock sim: simulated seconds per wall second "
                                      "where the machine keeps up; 0: as fast as lockstep "
                                      "allows", "", 0.0, 1000.0)
    lockstep_timeout: float = setting(3.0, "clock sim: an agent silent this long [wall] "
                                      "after its first command is declared dead", "s", 0.0,
                                      3600.0, low_open=True)
    startup_timeout: float = setting(60.0, "clock sim: the longest an agent may take to "
                                     "send its first command [wall]", "s", 0.0, 3600.0,
                                     low_open=True)
    control_rate: float = setting(50.0, "clock sim: the agents' control rate", "Hz", 1.0,
                                  1000.0)
    control_phases: tuple = setting((0.0,), "clock sim: each agent's control phase, in the "
                                    "scenario's order, or one for all", "s")
    start_delays: tuple = setting((0.0,), "clock sim: when each agent starts after go, in "
                                  "the scenario's order, or one for all", "s")
    cmd_stamped: bool = setting(False, "clock wall: commands are geometry_msgs/TwistStamped "
                                "(on the sim clock they come on /vtube/sim_commands)")


class SimNode(TickingNode):
    """Vehicles seen through a motion capture model."""

    def __init__(self, **kwargs):
        super().__init__("vtube_sim", **kwargs)
        p = declare_settings(self, SimParams)
        if not p.scenario_file:
            raise ValueError("parameter scenario_file: must name a scenario YAML file")
        scenario = load_scenario(p.scenario_file)
        # The loop: the scenario's sim section, overridden by parameters; the batch-only
        # keys (step, duration, control rate, start spread) are not the sim node's.
        loop = declare_settings(self, LoopSettings, defaults=scenario.sim.as_dict(),
                                skip=BATCH_ONLY)
        mocap_rate = loop.mocap_rate or DEFAULT_MOCAP_RATE
        self.names = scenario.names
        self.frame_id = scenario.tube.frame_id
        self.vehicle = make_vehicle(loop)
        self.state = VehicleState.at_rest(scenario.positions)
        m = len(self.names)
        self.commands = np.zeros((m, 2))
        self.command_time = np.full(m, -np.inf)
        self.pending: list[tuple[float, int, np.ndarray]] = []  # (arrival, agent, command)
        self.rejected = 0
        self.delays: list[float] = []  # publish to arrival of the commands since the last report
        self.cmd_timeout = p.cmd_timeout
        self.command_latency = loop.command_latency  # the link's, on top of delivery
        self.physics_step = 1.0 / p.physics_rate
        self.mocap = make_mocap(loop)
        self.clock_offset = time.time() - time.monotonic()
        self.lockstep = p.clock == "sim"
        # On the sim clock every frame must reach the agents (they count them): reliable;
        # their own poses are one message a frame, not a topic per agent.
        pose_qos = qos.SIM_POSE_QOS if self.lockstep else qos.POSE_QOS
        self.pose_pubs = [] if self.lockstep else [
            self.create_publisher(PoseStamped, pose_topic(n), pose_qos) for n in self.names]
        self.bodies_pub = self.create_publisher(PoseArray, BODIES_TOPIC, pose_qos) \
            if self.lockstep else None
        self.array_pub = self.create_publisher(PoseArray, POSES_TOPIC, pose_qos)
        self.truth_pub = self.create_publisher(PoseArray, GROUND_TRUTH_TOPIC, qos.POSE_QOS)
        self.names_pub = self.create_publisher(String, AGENT_NAMES_TOPIC, qos.LATCHED_QOS)
        self.names_pub.publish(encode_string(",".join(self.names)))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                              qos.DIAGNOSTICS_QOS)
        self.every(1.0, self._publish_diagnostics)
        if self.lockstep:
            self._start_lockstep(p, loop, scenario, mocap_rate)
            return
        for i, name in enumerate(self.names):
            self.subscribe(TwistStamped if p.cmd_stamped else Twist, cmd_topic(name),
                           lambda data, arrival, i=i: self._on_cmd(i, data, arrival,
                                                                    p.cmd_stamped),
                           qos.SIM_CMD_QOS, raw=True, with_info=True)
        self.last_physics = time.monotonic()
        # The scenario's faults count from go (the swarm command), on the wall.
        self.links = Links.of(scenario) if scenario.faults else None
        self.go_at: float | None = None
        self.silent = np.zeros(m, bool)
        self.silent_after = max(SILENT_AFTER, 2.0 * self.cmd_timeout)
        if self.links is not None:
            self.subscribe(String, COMMAND_TOPIC, self._on_wall_command, qos.LATCHED_QOS,
                           raw=True)
        self.every(1.0 / mocap_rate, self._on_mocap)

    # ------------------------------------------------------------------ the sim clock
    def _start_lockstep(self, p: SimParams, loop, scenario, mocap_rate: float) -> None:
        m = len(self.names)
        phases = p.control_phases
        if len(phases) not in (1, m):
            raise ValueError(f"parameter control_phases: one per agent ({m}) or one for all, "
                             f"got {len(phases)}")
        period = 1.0 / p.control_rate
        for value in phases:
            if not 0.0 <= value < period:
                raise ValueError(f"parameter control_phases: each in [0, 1 / control_rate = "
                                 f"{period:g} s), got {value!r}")
        starts = p.start_delays
        if len(starts) not in (1, m) or min(starts) < 0:
            raise ValueError(f"parameter start_delays: one per agent ({m}) or one for all, "
                             f"each >= 0, got {list(starts)}")
        self.world = LockstepWorld(loop, self.vehicle, scenario.positions, p.control_rate,
                                   np.resize(np.array(phases, float), m),
                                   np.resize(np.array(starts, float), m), p.cmd_timeout,
                                   mocap_rate, Links.of(scenario))
        self.params = p
        self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, qos.CLOCK_QOS)
        # The agents' instants, with how many messages each counted topic has had.
        self.instant_pub = self.create_publisher(UInt64MultiArray, SIM_INSTANT_TOPIC,
                                                 qos.CLOCK_QOS)
        counted = [POSES_TOPIC, BODIES_TOPIC]
        self.topics_pub = self.create_publisher(String, SIM_TOPICS_TOPIC, qos.LATCHED_QOS)
        self.topics_pub.publish(encode_string(",".join(counted)))
        self.counts = np.zeros(len(counted), dtype=np.int64)
        self.go_pub = self.create_publisher(Clock, GO_TIME_TOPIC, qos.LATCHED_QOS)
        self.subscribe(String, COMMAND_TOPIC, self._on_swarm_command, qos.LATCHED_QOS,
                       raw=True)
        self.index = {name: i for i, name in enumerate(self.names)}
        self.strangers: set[str] = set()  # names in commands that are no agent of the sim
        self.subscribe(MultiDOFJointTrajectory, SIM_COMMANDS_TOPIC, self._on_commands,
                       qos.SIM_COMMANDS_QOS, raw=True)
        self.started_wall = time.monotonic()
        self.waits = Waits(m)
        self.clock_sent = -math.inf  # [wall]
        self.pace: tuple[float, int] | None = None  # (wall, simulated [ns]) it counts from
        self.go_wall: float | None = None  # [wall] when go took effect
        self.go_seen = False
        self.deaths: list[str] = []
        self.idle_at = -math.inf  # [wall] the last _idle
        self.asked: dict[int, np.ndarray] = {}  # instant [ns] -> its counts, while awaited
        self.turn = self._turn_lockstep
        self.clock_pub.publish(encode_clock(0))

    def _on_swarm_command(self, data: bytes) -> None:
        if decode_string(data).strip() == GO and not self.go_seen:
            self.go_seen = True
            go_ns = self.world.see_go()
            self.go_pub.publish(encode_clock(go_ns))
            self.get_logger().info(f"go takes effect at t = {go_ns * 1e-9:.3f} s")

    def _publish_instant(self, t_ns: int, counts: np.ndarray) -> None:
        """An instant (the agents', counted), then ``/clock`` at hand-out's instant."""
        world = self.world
        self.instant_pub.publish(encode_uint64_array([t_ns, world.go_ns or 0, *counts]))
        self.clock_pub.publish(encode_clock(world.clock_ns))
        self.clock_sent = time.monotonic()

    def _turn_lockstep(self, executor) -> None:
        """One turn of the sim clock: step the world as far as the commands that have come
        allow and hand out what it may, publishing each capture's truth, each instant's
        frames, then the instant; where it can do nothing, wait for commands (declaring
        dead, past its deadline, an agent the vehicles wait for) or for the pace."""
        wall = time.monotonic()
        world = self.world
        limit, sleep = self._pace_limit(wall)
        done = world.progress(limit)
        for t_ns, positions in done.truths:
            sec, nanosec = divmod(t_ns, 1_000_000_000)
            self.truth_pub.publish(encode_pose_array(sec, nanosec, self.frame_id, positions))
        origin = world.origin_ns
        for instant in done.instants:
            for frame in instant.frames:
                self._publish_frame(frame, lambda t: divmod(origin + ns(t), 1_000_000_000))
            # An instant that brings the agents nothing and asks nothing of them (a
            # capture still on its way, a record, a command that starts to act) is not
            # published.
            if instant.brings_anything:
                if len(instant.due):
                    self.asked[instant.t_ns] = self.counts.copy()
                self._publish_instant(instant.t_ns, self.counts)
        if done.instants:
            self._forget_answered()
        if world.started and self.go_wall is None:
            self.go_wall = time.monotonic()
        self._idle(executor)
        if done.truths or done.instants:
            return
        blocking = world.blocking()
        if not blocking:
            if sleep > 0:
                time.sleep(sleep)
            return
        self._deadlines(self.waits.update(blocking, wall), wall)
        if wall - self.clock_sent >= CLOCK_REPEAT:
            self._repeat(blocking)
        # Only the subscriptions that have a message: 100 commands' takes a turn cost the
        # sim a fifth of its time.
        self.take_all(wait_for_messages(executor, [self], LOCKSTEP_WAIT))

    def _repeat(self, blocking) -> None:
        """Every instant the vehicles wait for, again (its counts as they were): a process
        that answered it sends its commands again, one that joined late gets it."""
        stamps = {s for _, s in blocking}
        for t_ns in sorted(stamps):
            self._publish_instant(t_ns, self.asked.get(t_ns, self.counts))

    def _forget_answered(self) -> None:
        """The counts of instants every agent has answered are needed no more."""
        awaited = {s for _, s in self.world.awaited}
        for t_ns in [t for t in self.asked if t not in awaited]:
            del self.asked[t_ns]

    def _deadlines(self, silent: dict[int, float], wall: float) -> None:
        """Declare dead, in one line each, the agents the vehicles wait for that are silent
        past their deadline: ``lockstep_timeout`` since the vehicles began to wait for them
        or since their last command, whichever is later (``Waits``); ``startup_timeout``
        from the sim's start before their first."""
        p = self.params
        for i, quiet in sorted(silent.items()):
            joined = self.waits.joined(i)
            if (quiet if joined else wall - self.started_wall) > \
                    (p.lockstep_timeout if joined else p.startup_timeout):
                self.world.kill(int(i))
                what = f"silent for {quiet:.1f} s" if joined else \
                    f"no command in {p.startup_timeout:g} s since the sim started"
                line = (f"{self.names[i]} is dead: {what} at t = "
                        f"{self.world.clock_ns * 1e-9:.3f} s; its vehicle stops after "
                        f"cmd_timeout {p.cmd_timeout:g} s; the run goes on")
                self.deaths.append(self.names[i])
                self.get_logger().error(line)

    def _pace_limit(self, wall: float) -> tuple[int, float]:
        """How far the wall clock lets simulated time go now (``real_time_factor``) [ns],
        and how long to sleep [s] if the next instant is beyond it."""
        rate = self.params.real_time_factor
        if rate <= 0:
            return NEVER, 0.0
        world = self.world
        t_ns = world.next_instant()
        if self.pace is None:
            self.pace = (wall, world.clock_ns)
        start_wall, start_ns = self.pace
        target = start_wall + (t_ns - start_ns) * 1e-9 / rate
        if wall - target > 0.1:  # fell behind: slower from here, no burst to catch up
            self.pace = (wall, t_ns)
            return t_ns, 0.0
        limit = start_ns + int((wall - start_wall) * rate * 1e9)
        return limit, min(max(target - wall, 0.0), LOCKSTEP_WAIT)

    def _idle(self, executor) -> None:
        """The executor, the periodic jobs (diagnostics), on the wall clock, and what came
        while nobody was awaited (the swarm command), every ``LOCKSTEP_WAIT``."""
        wall = time.monotonic()
        if wall - self.idle_at >= LOCKSTEP_WAIT:
            self.idle_at = wall
            self.take_all()
            turn_executor(executor)
            self.run_due(wall)

    def _on_commands(self, data: bytes) -> None:
        """On the sim clock: one agent process's commands of one instant."""
        try:
            sec, nanosec, _, names, velocities = decode_named_velocities(data)
        except ValueError:
            self.rejected += 1
            return
        stamp_ns = sec * 1_000_000_000 + nanosec
        for name, v in zip(names, velocities, strict=True):
            i = self.index.get(name)
            if i is None:
                if name not in self.strangers:
                    self.strangers.add(name)
                    self.get_logger().error(f"{SIM_COMMANDS_TOPIC}: {name!r} is none of the "
                                            f"scenario's agents: its commands are ignored")
                continue
            if not np.all(np.isfinite(v)):
                self.rejected += 1
            elif self.world.answer(i, stamp_ns, v):
                self.waits.answered(i, time.monotonic())

    def _on_cmd(self, i: int, data: bytes, arrival: Arrival, stamped: bool = False) -> None:
        try:
            v = decode_twist_stamped(data)[3] if stamped else decode_twist(data)
        except ValueError:
            v = np.full(2, np.nan)
        if not np.all(np.isfinite(v)):
            self.rejected += 1
            return
        # A command acts from when it arrived, not from when this loop got to it: if the
        # loop stalls, the vehicles still followed each command in its turn. It cannot have
        # arrived after now: a wall clock stepped forward (NTP) must not hold it back.
        arrived = min(arrival.received - self.clock_offset, time.monotonic())
        if self.links is not None and self.go_at is not None and \
                not self.links.up(np.array([i]), arrived - self.go_at)[0]:
            return  # its link is down (a scenario's fault): the vehicle never gets it
        self.pending.append((arrived + self.command_latency, i, v))
        self.delays.append(arrival.received - arrival.sent)

    def advance(self, now: float) -> None:
        """Physics: integrate from the last advance to ``now`` [s, monotonic], applying each
        command from its arrival (and ``command_latency`` after it), in steps of at most
        ``physics_step``."""
        events = sorted(self.pending, key=lambda e: e[0])
        # Commands that act only later (command_latency) wait for a later advance.
        self.pending = [e for e in events if e[0] > now]
        events = events[:len(events) - len(self.pending)]
        t = self.last_physics
        for at, i, v in [*events, (now, -1, None)]:
            at = min(max(at, t), now)
            if i >= 0 and at - t < COMMAND_MERGE:
                at = t  # with the commands just before it: one container's burst
            while t < at:
                dt = min(self.physics_step, at - t)
                fresh = t - self.command_time <= self.cmd_timeout
                commands = np.where(fresh[:, None], self.commands, 0.0)
                self.state = self.vehicle.step(self.state, commands, dt)
                t += dt
            if i >= 0:
                self.commands[i] = v
                self.command_time[i] = at
        self.last_physics = now

    def _stamp(self, t: float) -> tuple[int, int]:
        return divmod(int(round((t + self.clock_offset) * 1e9)), 1_000_000_000)

    def _on_wall_command(self, data: bytes) -> None:
        if decode_string(data).strip() == GO and self.go_at is None:
            self.go_at = time.monotonic()

    def _watch_silence(self, now: float) -> None:
        """Name, in one line each, the agents whose commands stopped (and came back)."""
        silent = (now - self.command_time > self.silent_after) & np.isfinite(self.command_time)
        if (silent == self.silent).all():
            return
        for i in np.flatnonzero(silent & ~self.silent):
            self.get_logger().error(
                f"{self.names[i]} is silent: no command for {now - self.command_time[i]:.1f} "
                f"s; its vehicle holds still (cmd_timeout {self.cmd_timeout:g} s)")
        for i in np.flatnonzero(~silent & self.silent):
            self.get_logger().info(f"{self.names[i]} commands again")
        self.silent = silent
        self._publish_diagnostics(now)

    def _on_mocap(self, now: float) -> None:
        self.advance(now)
        self._watch_silence(time.monotonic())
        self.mocap.capture(now, self.state.position)
        sec, nanosec = self._stamp(now)
        self.truth_pub.publish(encode_pose_array(sec, nanosec, self.frame_id,
                                                 self.state.position))
        for frame in self.mocap.deliver(now):
            self._publish_frame(frame, self._stamp)

    def _publish_frame(self, frame, stamp) -> None:
        """Each visible ``/<name>/pose`` of a frame (on the sim clock ``/vtube/bodies``),
        then ``/vtube/poses``, stamped ``stamp(frame.stamp)``; on the sim clock both counted.
        Published as CDR bytes built with numpy (vtube_msgs_py.cdr): far cheaper than
        building and serialising 21 message objects 120 times a second."""
        sec, nanosec = stamp(frame.stamp)
        if self.lockstep:  # every body in one message, NaN where the frame misses it
            bodies = np.where(frame.visible[:, None], frame.positions, np.nan)
            self.bodies_pub.publish(encode_pose_array(sec, nanosec, self.frame_id, bodies))
        else:
            for i in np.flatnonzero(frame.visible):
                self.pose_pubs[i].publish(encode_pose_stamped(
                    sec, nanosec, self.frame_id, frame.positions[i, 0],
                    frame.positions[i, 1]))
        self.array_pub.publish(encode_pose_array(sec, nanosec, self.frame_id,
                                                 frame.positions[frame.visible]))
        if self.lockstep:
            self.counts += 1

    def _publish_diagnostics(self, now: float) -> None:
        if self.lockstep:
            self._publish_lockstep_diagnostics()
            return
        stale = time.monotonic() - self.command_time > self.cmd_timeout
        silent = [n for n, s in zip(self.names, self.silent, strict=True) if s]
        if silent:
            level, message = 2, "silent: " + ", ".join(silent)
        elif stale.any():
            level, message = 1, "holding still (no fresh cmd_vel): " + ", ".join(
                n for n, s in zip(self.names, stale, strict=True) if s)
        else:
            level, message = 0, "all agents commanded"
        # How late commands reach the vehicles (publish to arrival, over the last second): a
        # delay that the agents' model of themselves does not have.
        delays = np.array(self.delays) * 1e3
        self.delays.clear()
        values = {"agents": len(self.names), "rejected_commands": self.rejected,
                  "silent": ",".join(silent)}
        if len(delays):
            values["command_delay_p99_ms"] = f"{np.percentile(delays, 99):.1f}"
            values["command_delay_max_ms"] = f"{delays.max():.1f}"
        self.diag_pub.publish(diagnostics(
            self.get_clock().now().to_msg(), "vtube_sim", "sim", level, message, values))


    def _publish_lockstep_diagnostics(self) -> None:
        """The sim clock: simulated time, the achieved real-time factor since go, and the
        dead agents."""
        world = self.world
        values = {"agents": len(self.names), "clock": "sim",
                  "sim_time": f"{world.clock_ns * 1e-9:.3f}",
                  "rejected_commands": self.rejected,
                  "dead": ",".join(self.deaths)}
        if world.started and self.go_wall is not None:
            wall = time.monotonic() - self.go_wall
            values["go_time"] = f"{world.origin_ns * 1e-9:.3f}"
            if wall > 0:
                values["real_time_factor"] = f"{world.tau(world.t_ns) / wall:.3f}"
        level, message = (2, "dead: " + ", ".join(self.deaths)) if self.deaths else \
            (0, "lockstep with every agent")
        waiting = sorted({i for i, s in world.blocking() if (i, s) in self.waits.since})
        if waiting:
            values["waiting_for"] = ",".join(self.names[i] for i in waiting)
        sec, nanosec = divmod(world.clock_ns, 1_000_000_000)
        self.diag_pub.publish(diagnostics(Time(sec=sec, nanosec=nanosec), "vtube_sim", "sim",
                                          level, message, values))


def main(args=None) -> int:
    return spin_node(lambda opts: SimNode(), "vtube-sim", args,
                     "Vehicles published like a motion capture system.",
                     errors=(ValueError, OSError, ScenarioError))


if __name__ == "__main__":
    sys.exit(main())
