"""Neighbour sources: how an agent node learns where the others are, behind one interface,
registered by name (the agent parameter ``neighbours``).

Room: node side (rclpy). A source subscribes to whatever carries the others' poses, decodes
each message (its own decoder, in its own module) and hands the positions to the agents'
host (:class:`~vtube_agent.hosting.AgentGroup`) with their measured age and receive time:
anonymous frames through ``on_pose_frame`` (its tracker associates them with tracks),
keyed positions through ``on_neighbour_pose``. A new mocap format is one new module here: a
:class:`NeighbourSource` subclass with its ``Settings`` (its node parameters), added to
:data:`SOURCES`.
"""

from __future__ import annotations

from typing import ClassVar

from vtube_msgs_py.settings import Settings


class NeighbourSource:
    """Feeds a host's agents with the other agents' positions.

    Args:
        node: The agent node (a ``TickingNode``: ``subscribe`` and ``every``).
        core: Where the positions go: the group of the host's agents
            (``vtube_agent.hosting.AgentGroup``), one agent's or many.
        settings: This source's settings (declared as node parameters).
        own_topic: The agent's own pose topic, never a neighbour (None: a host of many,
            whose agents each leave out their own).
    """

    name: ClassVar[str] = ""
    Settings: ClassVar[type[Settings]] = Settings

    def __init__(self, node, core, settings, own_topic: str | None):
        self.node, self.core, self.settings, self.own_topic = node, core, settings, own_topic


def sources() -> dict:
    """Every neighbour source, by name."""
    from vtube_agent.neighbours.pose_array import PoseArraySource
    from vtube_agent.neighbours.pose_topics import PoseTopicsSource

    return {s.name: s for s in (PoseArraySource, PoseTopicsSource)}


def source_class(name: str) -> type[NeighbourSource]:
    """The source registered as ``name``; ``ValueError`` naming the known ones."""
    known = sources()
    if name not in known:
        raise ValueError(f"parameter neighbours: must be one of {tuple(known)}, got {name!r}")
    return known[name]
