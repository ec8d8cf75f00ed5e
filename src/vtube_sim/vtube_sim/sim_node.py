"""``vtube-sim``: stands in for the drones and the motion capture system.

Room: node. Subscribes every ``/<name>/cmd_vel``. A job at ``mocap_rate`` first advances
the physics to now, in steps of at most ``1 / physics_rate``, integrating single
integrators with the latest commands (an agent whose command is older than ``cmd_timeout``
gets zero velocity, like a drone's offboard failsafe), then publishes every
``/<name>/pose`` (``PoseStamped``, sensor-data QoS, stamped with the capture time) and the
aggregated ``/vtube/poses`` (``PoseArray``), with optional noise, latency and dropout. The
physics step never publishes. Names and initial positions come from the scenario file.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, Twist

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import encode_pose_array, encode_pose_stamped
from vtube_msgs_py.conversions import diagnostics, twist_to_velocity
from vtube_msgs_py.node_support import Param, TickingNode, declare, spin_node
from vtube_msgs_py.scenario import load_scenario
from vtube_sim.kinematics import MocapModel, single_integrator_step

PARAMS = [
    Param("scenario_file", "", "scenario YAML: agent names, initial positions, tube frame"),
    Param("physics_rate", 500.0, "integration rate [Hz]", 1.0, 10000.0),
    Param("mocap_rate", 120.0, "pose publishing rate [Hz]", 1.0, 1000.0),
    Param("cmd_timeout", 0.2, "commands older than this count as zero [s]", 1e-3, 60.0),
    Param("noise_std", 0.0, "mocap position noise, standard deviation per axis [m]", 0.0, 10.0),
    Param("latency", 0.0, "mocap latency [s]", 0.0, 10.0),
    Param("dropout", 0.0, "probability a body is missing from a mocap frame", 0.0, 0.99),
    Param("seed", 0, "random seed of the mocap model", 0, 2**31 - 1),
]


class SimNode(TickingNode):
    """Single-integrator agents seen through a mocap model."""

    def __init__(self, **kwargs):
        super().__init__("vtube_sim", **kwargs)
        p = declare(self, PARAMS)
        if not p["scenario_file"]:
            raise ValueError("parameter scenario_file: must name a scenario YAML file")
        scenario = load_scenario(p["scenario_file"])
        self.names = scenario.names
        self.frame_id = scenario.tube.frame_id
        self.positions = np.array(scenario.positions, dtype=float)
        m = len(self.names)
        self.commands = np.zeros((m, 2))
        self.command_time = np.full(m, -np.inf)
        self.rejected = 0
        self.cmd_timeout = p["cmd_timeout"]
        self.physics_step = 1.0 / p["physics_rate"]
        self.mocap = MocapModel(p["noise_std"], p["latency"], p["dropout"], p["seed"])
        self.mocap.record(time.monotonic(), self.positions)
        self.clock_offset = time.time() - time.monotonic()
        self.pose_pubs = [self.create_publisher(PoseStamped, qos.pose_topic(n), qos.POSE_QOS)
                          for n in self.names]
        self.array_pub = self.create_publisher(PoseArray, qos.POSES_TOPIC, qos.POSE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS_TOPIC,
                                              qos.DIAGNOSTICS_QOS)
        for i, name in enumerate(self.names):
            self.subscribe(Twist, qos.cmd_topic(name), lambda msg, i=i: self._on_cmd(i, msg),
                           qos.CMD_QOS)
        self.last_physics = time.monotonic()
        self.every(1.0 / p["mocap_rate"], self._on_mocap)
        self.every(1.0, self._publish_diagnostics)

    def _on_cmd(self, i: int, msg: Twist) -> None:
        v = twist_to_velocity(msg)
        if not np.all(np.isfinite(v)):
            self.rejected += 1
            return
        self.commands[i] = v
        self.command_time[i] = time.monotonic()

    def advance(self, now: float) -> None:
        """Physics: integrate from the last advance to ``now`` [s, monotonic]."""
        t = self.last_physics
        while t < now:
            dt = min(self.physics_step, now - t)
            fresh = t - self.command_time <= self.cmd_timeout
            velocities = np.where(fresh[:, None], self.commands, 0.0)
            self.positions = single_integrator_step(self.positions, velocities, dt)
            t += dt
        self.last_physics = now
        self.mocap.record(now, self.positions)

    def _on_mocap(self, now: float) -> None:
        self.advance(now)
        frame = self.mocap.observe(now)
        if frame is None:
            return
        capture, positions, visible = frame
        # Published as CDR bytes built with numpy (vtube_msgs_py.cdr): far cheaper than
        # building and serialising 21 message objects 120 times a second.
        ns = int(round((capture + self.clock_offset) * 1e9))
        sec, nanosec = divmod(ns, 1_000_000_000)
        for i in np.flatnonzero(visible):
            self.pose_pubs[i].publish(encode_pose_stamped(
                sec, nanosec, self.frame_id, positions[i, 0], positions[i, 1]))
        self.array_pub.publish(encode_pose_array(sec, nanosec, self.frame_id,
                                                 positions[visible]))

    def _publish_diagnostics(self, now: float) -> None:
        stale = time.monotonic() - self.command_time > self.cmd_timeout
        if stale.any():
            level, message = 1, "holding still (no fresh cmd_vel): " + ", ".join(
                n for n, s in zip(self.names, stale, strict=True) if s)
        else:
            level, message = 0, "all agents commanded"
        self.diag_pub.publish(diagnostics(
            self.get_clock().now().to_msg(), "vtube_sim", "sim", level, message,
            {"agents": len(self.names), "rejected_commands": self.rejected}))


def main(args=None) -> int:
    return spin_node(lambda opts: SimNode(), "vtube-sim", args,
                     "Single-integrator agents published like a motion capture system.")


if __name__ == "__main__":
    sys.exit(main())
