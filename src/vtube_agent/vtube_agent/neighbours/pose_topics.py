"""Neighbours from one ``geometry_msgs/PoseStamped`` topic per body, found by discovery
(``vrpn_mocap``'s ``/vrpn_mocap/<body>/pose``): keyed positions, one track per topic.

Room: node side. Decodes the raw CDR bytes with numpy (``vtube_msgs_py.cdr``).
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass

from geometry_msgs.msg import PoseStamped

from vtube_agent.neighbours import NeighbourSource
from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_pose_stamped
from vtube_msgs_py.settings import Settings, setting

POSE_TYPE = "geometry_msgs/msg/PoseStamped"


@dataclass(frozen=True)
class PoseTopicsSettings(Settings):
    SECTION = "parameter"

    neighbour_pattern: str = setting("/*/pose", "glob of neighbour PoseStamped topics")
    discovery_period: float = setting(1.0, "how often to look for new topics", "s", 0.05,
                                      60.0)


class PoseTopicsSource(NeighbourSource):
    """``neighbours: topics``."""

    name = "topics"
    Settings = PoseTopicsSettings

    def __init__(self, node, core, settings, own_topic):
        super().__init__(node, core, settings, own_topic)
        self.subscriptions = {}
        node.every(settings.discovery_period, self._discover)

    def _discover(self, now: float) -> None:
        for topic, types in self.node.get_topic_names_and_types():
            if (topic in self.subscriptions or topic == self.own_topic
                    or POSE_TYPE not in types
                    or not fnmatch.fnmatchcase(topic, self.settings.neighbour_pattern)):
                continue
            self.subscriptions[topic] = self.node.subscribe(
                PoseStamped, topic, lambda data, key=topic: self._on_pose(key, data),
                qos.SIM_POSE_QOS if self.node.sim_clock is not None else qos.POSE_QOS,
                raw=True)

    def _on_pose(self, key: str, data: bytes) -> None:
        received = self.node.now()
        try:
            sec, nanosec, frame, position, _ = decode_pose_stamped(data)
        except ValueError as exc:
            self.core.reject(f"{key}: {exc}", received)
            return
        self.core.on_neighbour_pose(key, position, frame, self.node.age(sec, nanosec), received)
