"""The launcher's live monitor: a node that watches the simulator's ground truth and keeps
the progress line (who has passed, the smallest distances so far).

Room: node (in the launcher's process). The latest frame is cached; a 10 Hz job evaluates
it with the one metrics module (``vtube_analysis.metrics``).
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseArray
from vtube_analysis.metrics import snapshot

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_pose_array
from vtube_msgs_py.node_support import TickingNode
from vtube_msgs_py.scenario import Scenario
from vtube_msgs_py.topics import GROUND_TRUTH_TOPIC


class Monitor(TickingNode):
    """Progress of a run from ``/vtube/ground_truth``."""

    def __init__(self, scenario: Scenario, **kwargs):
        super().__init__("vtube_launch_monitor", **kwargs)
        self.scenario = scenario
        self.latest = None
        self.passed = np.zeros(scenario.n_agents, bool)
        self.first_positions = None
        self.min_pair, self.min_boundary = np.inf, np.inf
        self.subscribe(PoseArray, GROUND_TRUTH_TOPIC, lambda data: setattr(self, "latest", data),
                       qos.POSE_QOS, raw=True)
        self.every(0.1, self._update)

    def _update(self, now: float) -> None:
        if self.latest is None:
            return
        positions = decode_pose_array(self.latest)[3]
        if len(positions) != self.scenario.n_agents:
            return
        if self.first_positions is None:
            self.first_positions = positions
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

    def moved(self, tolerance: float = 1e-6) -> bool:
        """Whether any agent has left its first seen position."""
        if self.first_positions is None or self.latest is None:
            return False
        now = decode_pose_array(self.latest)[3]
        return len(now) == len(self.first_positions) and bool(
            np.abs(now - self.first_positions).max() > tolerance)

    def line(self, elapsed: float) -> str:
        pair = "n/a" if not np.isfinite(self.min_pair) else f"{self.min_pair:.3f} m"
        bound = "n/a" if not np.isfinite(self.min_boundary) else f"{self.min_boundary:.3f} m"
        return (f"[{elapsed:6.1f} s] passed {self.passed_count}/{self.scenario.n_agents}  "
                f"min pair {pair}  min boundary {bound}")
