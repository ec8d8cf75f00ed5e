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
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, Twist
from std_msgs.msg import String

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_twist, encode_pose_array, encode_pose_stamped, encode_string
from vtube_msgs_py.conversions import diagnostics
from vtube_msgs_py.node_support import Arrival, TickingNode, declare_settings, spin_node
from vtube_msgs_py.scenario import ScenarioError, load_scenario
from vtube_msgs_py.settings import LoopSettings, Settings, setting
from vtube_msgs_py.topics import (
    AGENT_NAMES_TOPIC,
    DIAGNOSTICS_TOPIC,
    GROUND_TRUTH_TOPIC,
    POSES_TOPIC,
    cmd_topic,
    pose_topic,
)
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
        self.pose_pubs = [self.create_publisher(PoseStamped, pose_topic(n), qos.POSE_QOS)
                          for n in self.names]
        self.array_pub = self.create_publisher(PoseArray, POSES_TOPIC, qos.POSE_QOS)
        self.truth_pub = self.create_publisher(PoseArray, GROUND_TRUTH_TOPIC, qos.POSE_QOS)
        self.names_pub = self.create_publisher(String, AGENT_NAMES_TOPIC, qos.LATCHED_QOS)
        self.names_pub.publish(encode_string(",".join(self.names)))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                              qos.DIAGNOSTICS_QOS)
        for i, name in enumerate(self.names):
            self.subscribe(Twist, cmd_topic(name),
                           lambda data, arrival, i=i: self._on_cmd(i, data, arrival),
                           qos.SIM_CMD_QOS, raw=True, with_info=True)
        self.last_physics = time.monotonic()
        self.every(1.0 / mocap_rate, self._on_mocap)
        self.every(1.0, self._publish_diagnostics)

    def _on_cmd(self, i: int, data: bytes, arrival: Arrival) -> None:
        try:
            v = decode_twist(data)
        except ValueError:
            v = np.full(2, np.nan)
        if not np.all(np.isfinite(v)):
            self.rejected += 1
            return
        # A command acts from when it arrived, not from when this loop got to it: if the
        # loop stalls, the vehicles still followed each command in its turn. It cannot have
        # arrived after now: a wall clock stepped forward (NTP) must not hold it back.
        arrived = min(arrival.received - self.clock_offset, time.monotonic())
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

    def _on_mocap(self, now: float) -> None:
        self.advance(now)
        self.mocap.capture(now, self.state.position)
        sec, nanosec = self._stamp(now)
        self.truth_pub.publish(encode_pose_array(sec, nanosec, self.frame_id,
                                                 self.state.position))
        # Published as CDR bytes built with numpy (vtube_msgs_py.cdr): far cheaper than
        # building and serialising 21 message objects 120 times a second.
        for frame in self.mocap.deliver(now):
            sec, nanosec = self._stamp(frame.stamp)
            for i in np.flatnonzero(frame.visible):
                self.pose_pubs[i].publish(encode_pose_stamped(
                    sec, nanosec, self.frame_id, frame.positions[i, 0], frame.positions[i, 1]))
            self.array_pub.publish(encode_pose_array(sec, nanosec, self.frame_id,
                                                     frame.positions[frame.visible]))

    def _publish_diagnostics(self, now: float) -> None:
        stale = time.monotonic() - self.command_time > self.cmd_timeout
        if stale.any():
            level, message = 1, "holding still (no fresh cmd_vel): " + ", ".join(
                n for n, s in zip(self.names, stale, strict=True) if s)
        else:
            level, message = 0, "all agents commanded"
        # How late commands reach the vehicles (publish to arrival, over the last second): a
        # delay that the agents' model of themselves does not have.
        delays = np.array(self.delays) * 1e3
        self.delays.clear()
        values = {"agents": len(self.names), "rejected_commands": self.rejected}
        if len(delays):
            values["command_delay_p99_ms"] = f"{np.percentile(delays, 99):.1f}"
            values["command_delay_max_ms"] = f"{delays.max():.1f}"
        self.diag_pub.publish(diagnostics(
            self.get_clock().now().to_msg(), "vtube_sim", "sim", level, message, values))


def main(args=None) -> int:
    return spin_node(lambda opts: SimNode(), "vtube-sim", args,
                     "Vehicles published like a motion capture system.",
                     errors=(ValueError, OSError, ScenarioError))


if __name__ == "__main__":
    sys.exit(main())
