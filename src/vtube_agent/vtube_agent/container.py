"""``vtube-agent-container --names A B ...``: several agent nodes in one process.

Room: process hosting. Each agent is still its own ``AgentNode`` with its own parameters
(from ``--ros-args --params-file``, keyed by node name = agent name), its own inputs and
its own command; only the process, the DDS participant and the spin loop are shared. This
is the option for machines where one process per agent cannot hold the control rate (on a
2-core machine 20 agent processes saturate the CPU: see the README's measurements).
"""

from __future__ import annotations

import argparse
import signal
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from vtube_agent.node import AgentNode
from vtube_msgs_py.node_support import make_executor, step_nodes
from vtube_msgs_py.tube import TubeError


def main(args=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-agent-container", description=__doc__)
    parser.add_argument("--names", nargs="+", required=True, help="agent (node) names")
    parser.add_argument("--executor", choices=("events", "single"), default="events")
    argv = sys.argv if args is None else list(args)
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.append(True))
    nodes = []
    try:
        try:
            nodes = [AgentNode(node_name=name) for name in opts.names]
        except (ValueError, TubeError, ParameterException) as exc:
            print(f"vtube-agent-container: error: {exc}", file=sys.stderr)
            return 2
        executor = make_executor(opts.executor)
        for node in nodes:
            executor.add_node(node)
        while not stop and rclpy.ok():
            step_nodes(executor, nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
