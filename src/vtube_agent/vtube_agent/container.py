"""``vtube-agent-container --names A B ...``: several agent nodes in one process, computed
together.

Room: process hosting. Each agent is still its own ``AgentNode`` with its own parameters
(from ``--ros-args --params-file``, keyed by the node's name, or by its full name where it
has a namespace: ``--names /cf7/agent /cf8/agent`` hosts agents ``cf7`` and ``cf8`` on
``/cf7/pose``, ``/cf7/cmd_vel``, ...), its own pose, its own
state, failsafes, diagnostics and command topic. The process shares the DDS participant,
the spin loop, one subscription to the neighbours' poses (each ``/vtube/poses`` frame
decoded and tracked once) and one control job that steps every agent in one law call and
one guard call (``vtube_agent.hosting``): what each agent gets is what it would get alone.
The agents must share ``control_rate`` and the neighbour source. This is how one computer
flies many agents (on a 2-core machine 20 agent processes saturate the CPU: see
docs/speed.md).
"""

from __future__ import annotations

import argparse
import sys

from vtube_agent.node import AgentNode, host
from vtube_msgs_py.node_support import spin_node
from vtube_msgs_py.tube import TubeError


def _node(name: str) -> AgentNode:
    """``NAME`` (a node in no namespace) or ``/NAMESPACE/NAME``."""
    if name.startswith("/"):
        namespace, _, node = name.rpartition("/")
        return AgentNode(node_name=node, namespace=namespace or "/", hosted=True)
    return AgentNode(node_name=name, hosted=True)


def _nodes(names: list[str]) -> list[AgentNode]:
    nodes = [_node(name) for name in names]
    host(nodes[0], nodes)
    return nodes


def main(args=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-agent-container",
                                     description="Several vtube agent nodes in one process.")
    parser.add_argument("--names", nargs="+", required=True,
                        help="node names (the agents' names), or full names /NAMESPACE/NODE "
                             "(the agents named by their namespaces)")
    return spin_node(lambda opts: _nodes(opts.names),
                     "vtube-agent-container", args, errors=(ValueError, TubeError),
                     parser=parser)


if __name__ == "__main__":
    sys.exit(main())
