"""``vtube-agent-container --names A B ...``: several agent nodes in one process.

Room: process hosting. Each agent is still its own ``AgentNode`` with its own parameters
(from ``--ros-args --params-file``, keyed by node name = agent name), its own inputs and
its own command; only the process, the DDS participant and the spin loop are shared. This
is the option for machines where one process per agent cannot hold the control rate (on a
2-core machine 20 agent processes saturate the CPU: see the README's measurements).
"""

from __future__ import annotations

import argparse
import sys

from vtube_agent.node import AgentNode
from vtube_msgs_py.node_support import spin_node
from vtube_msgs_py.tube import TubeError


def main(args=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-agent-container",
                                     description="Several vtube agent nodes in one process.")
    parser.add_argument("--names", nargs="+", required=True, help="agent (node) names")
    return spin_node(lambda opts: [AgentNode(node_name=name) for name in opts.names],
                     "vtube-agent-container", args, errors=(ValueError, TubeError),
                     parser=parser)


if __name__ == "__main__":
    sys.exit(main())
