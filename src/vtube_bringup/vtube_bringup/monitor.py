"""The launcher's live monitor: a node that watches the simulator's ground truth and keeps
the progress line (who has passed, the smallest distances so far), which agents are ready
(their diagnostics), which the sim names dead or silent (its diagnostics), who is at rest,
and the swarm command.

Room: node (in the launcher's process). The latest frame is cached; a 10 Hz job evaluates
it with the one metrics module (``vtube_analysis.metrics``).
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from vtube_analysis.metrics import REST_END, settled, snapshot
from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_clock, decode_pose_array, decode_string, encode_string
from vtube_msgs_py.node_support import TickingNode
from vtube_msgs_py.scenario import Scenario
from vtube_msgs_py.topics import (
    COMMAND_REQUEST_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    GO_TIME_TOPIC,
    GROUND_TRUTH_TOPIC,
)

#: Agent states that mean "at rest in its parking slot".
PARKED_STATES = ("parked", "landed")


class Monitor(TickingNode):
    """Progress of a run from ``/vtube/ground_truth``."""

    sim_turn_period = 0.02  # [s, wall] on simulated time: see TickingNode

    def __init__(self, scenario: Scenario, **kwargs):
        super().__init__("vtube_launch_monitor", **kwargs)
        self.scenario = scenario
        self.latest = None
        self.passed = np.zeros(scenario.n_agents, bool)
        self.first_positions = None
        self.min_pair, self.min_boundary = np.inf, np.inf
        self.states: dict[str, str] = {}  # agent: state from its last diagnostics
        self.heard: set[str] = set()  # agents heard since they were last forgotten
        # Agents the sim names dead (sim clock) or silent (wall clock), newest first seen.
        self.sim_lost: dict[str, str] = {}
        self.track: deque[tuple[float, np.ndarray]] = deque()  # the last REST_END
        self.recorded_truth = 0  # ground truth messages the recorder has
        self.recorded_tube = 0  # tube messages the recorder has (the latched one: 1)
        self.command = None
        self.go_time: float | None = None  # when go took effect, on the sim clock [s]
        self.request_pub = self.create_publisher(String, COMMAND_REQUEST_TOPIC,
                                                 qos.COMMAND_REQUEST_QOS)
        self.truth_at: float | None = None  # [s, wall] the last ground truth came
        self.subscribe(PoseArray, GROUND_TRUTH_TOPIC, self._on_truth, qos.POSE_QOS, raw=True)
        self.subscribe(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics,
                       qos.DIAGNOSTICS_QOS)
        self.subscribe(String, COMMAND_TOPIC,
                       lambda data: setattr(self, "command", decode_string(data)),
                       qos.LATCHED_QOS, raw=True)
        self.subscribe(Clock, GO_TIME_TOPIC,
                       lambda data: setattr(self, "go_time", decode_clock(data) * 1e-9),
                       qos.LATCHED_QOS, raw=True)
        self.every(0.1, self._update)

    def _on_truth(self, data) -> None:
        self.latest = data
        self.truth_at = time.monotonic()

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name.startswith("vtube_agent: "):
                self.states[status.hardware_id] = values.get("state", "")
                self.heard.add(status.hardware_id)
            elif status.name == "vtube_sim":
                self.sim_lost = {
                    **{n: "the sim declared it dead (silent past --lockstep-timeout)"
                       for n in filter(None, values.get("dead", "").split(","))},
                    **{n: "the sim hears no command from it"
                       for n in filter(None, values.get("silent", "").split(","))}}
            elif status.name == "vtube_recorder":
                self.recorded_truth = int(values.get("ground_truth_messages", 0))
                self.recorded_tube = int(values.get("tube_messages", 0))

    def forget(self, names) -> None:
        """Forget that these agents were heard (their process died): whether they report
        again shows in :attr:`heard`."""
        self.heard -= set(names)

    def ready(self) -> bool:
        """Whether every agent reports that it waits for go (it has its tube and pose) and
        the recorder has the tube and is recording the ground truth: a run stopped at
        any moment after go leaves a bag that can be judged."""
        return self.recorded_truth > 0 and self.recorded_tube > 0 and all(
            self.states.get(n) == "waiting" for n in self.scenario.names)

    def request(self, command: str) -> None:
        """Ask the tube server to set the swarm command."""
        self.request_pub.publish(encode_string(command))

    def _update(self, now: float) -> None:
        if self.latest is None:
            return
        positions = decode_pose_array(self.latest)[3]
        if len(positions) != self.scenario.n_agents:
            return
        if self.first_positions is None:
            self.first_positions = positions
        self.track.append((now, positions))
        while len(self.track) > 1 and self.track[1][0] <= now - REST_END:
            self.track.popleft()
        snap = snapshot(self.scenario.tube, positions, self.passed)
        self.passed = snap.passed
        self.min_pair = min(self.min_pair, snap.min_pair)
        self.min_boundary = min(self.min_boundary, snap.min_boundary)

    @property
    def passed_count(self) -> int:
        return int(self.passed.sum())

    @property
    def all_passed(self) -> bool:
        return bool(self.passed.all())

    @property
    def parked_count(self) -> int:
        """Agents that report they are parked (or landed) in their slot."""
        return sum(self.states.get(n) in PARKED_STATES for n in self.scenario.names)

    def arrived(self) -> np.ndarray:
        """Who has passed (``fly_on``) or reports it is parked or landed ``(M,)``."""
        if self.scenario.on_arrival == "fly_on":
            return self.passed.copy()
        return np.array([self.states.get(n) in PARKED_STATES for n in self.scenario.names])

    def at_rest(self, since: float) -> np.ndarray:
        """Who has made less than ``r_s`` of progress along the tube in ``REST_END`` by the
        ground truth, counted from ``since`` (go) at the earliest ``(M,)``."""
        track = [(t, p) for t, p in self.track if t >= since]
        if not track or track[-1][0] - track[0][0] < REST_END - 1e-6:
            return np.zeros(self.scenario.n_agents, bool)
        return settled(self.scenario.tube, np.array([p for _, p in track]),
                       self.scenario.safety_radius)

    def all_done(self, dead, since: float) -> bool:
        """Every agent has arrived, is dead (``dead``: names) or has made less than ``r_s``
        of progress in ``REST_END`` since ``since`` (go) [s]."""
        dead = np.array([n in dead for n in self.scenario.names])
        return bool((self.arrived() | dead | self.at_rest(since)).all())

    def held_up(self) -> list[str]:
        """The agents that report they are held up."""
        return [n for n in self.scenario.names if self.states.get(n) == "held_up"]

    def moved(self, tolerance: float = 1e-6) -> bool:
        """Whether any agent has left its first seen position."""
        if self.first_positions is None or self.latest is None:
            return False
        now = decode_pose_array(self.latest)[3]
        return len(now) == len(self.first_positions) and bool(
            np.abs(now - self.first_positions).max() > tolerance)

    def line(self, elapsed: float, real_time_factor: float | None = None,
             dead=()) -> str:
        """The progress line at ``elapsed`` [s] since go (with the achieved real-time
        factor, on simulated time, and how many are ``dead`` and held up)."""
        pair = "n/a" if not np.isfinite(self.min_pair) else f"{self.min_pair:.3f} m"
        bound = "n/a" if not np.isfinite(self.min_boundary) else f"{self.min_boundary:.3f} m"
        parked = "" if self.scenario.on_arrival == "fly_on" else \
            f"  parked {self.parked_count}/{self.scenario.n_agents}"
        pace = "" if real_time_factor is None else f"  x{real_time_factor:.2f} real time"
        held = len(self.held_up())
        faults = (f"  dead {len(dead)}" if dead else "") + (f"  held up {held}" if held else "")
        return (f"[{elapsed:6.1f} s] passed {self.passed_count}/{self.scenario.n_agents}"
                f"{parked}{faults}  min pair {pair}  min boundary {bound}{pace}")
