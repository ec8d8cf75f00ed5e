"""Neighbours from one aggregated ``geometry_msgs/PoseArray`` of every agent, as
``/vtube/poses`` (the sim) or crazyswarm2's ``motion_capture_tracking`` ``/poses`` carry them:
anonymous positions, the agent itself among them.

Room: node side. Decodes the raw CDR bytes with numpy (``vtube_msgs_py.cdr``).
"""

from __future__ import annotations

from dataclasses import dataclass

from geometry_msgs.msg import PoseArray

from vtube_agent.neighbours import NeighbourSource
from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_pose_array
from vtube_msgs_py.settings import Settings, setting
from vtube_msgs_py.topics import POSES_TOPIC


@dataclass(frozen=True)
class PoseArraySettings(Settings):
    SECTION = "parameter"

    poses_topic: str = setting(POSES_TOPIC, "aggregated PoseArray of every agent")


class PoseArraySource(NeighbourSource):
    """``neighbours: poses``."""

    name = "poses"
    Settings = PoseArraySettings

    def __init__(self, node, core, settings, own_topic):
        super().__init__(node, core, settings, own_topic)
        profile = qos.SIM_POSE_QOS if node.sim_clock is not None else qos.POSE_QOS
        node.subscribe(PoseArray, settings.poses_topic, self._on_array, profile, raw=True)

    def _on_array(self, data: bytes) -> None:
        received = self.node.now()
        try:
            sec, nanosec, frame, positions = decode_pose_array(data)
        except ValueError as exc:
            self.core.reject(f"pose array: {exc}", received)
            return
        self.core.on_pose_frame(positions, frame, self.node.age(sec, nanosec), received)
