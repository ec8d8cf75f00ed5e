"""``vtube-ctl go | hold | status``: the operator's commands to a running swarm.

Room: command line tool (a short-lived node). Like any ROS tool it joins the environment's
``ROS_DOMAIN_ID`` (and ``ROS_AUTOMATIC_DISCOVERY_RANGE``).

* ``go`` / ``hold``: asks the tube server, which holds the swarm command latched on
  ``/vtube/command`` (so that agents that start later get it too), to set it, and waits for
  its confirmation. ``go --heartbeat`` then keeps the operator's heartbeat going on
  ``/vtube/heartbeat`` until Ctrl-C; agents with ``heartbeat_timeout`` hold when it stops.
* ``status``: one line per agent from its last ``/diagnostics``: level, state, quadrangle,
  pose-to-command latency, message; and the swarm command. An agent of the sim's
  (``/vtube/agent_names``) that the sim names dead or silent, or that said nothing within
  the timeout, has a line that says so.

Exit codes: 0; 1 if nothing answered in time; 2 for bad input; 130 after Ctrl-C (``go
--heartbeat`` ends that way by design and exits 0).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String

from vtube_analysis.bag import natural_key
from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_string, encode_string
from vtube_msgs_py.node_support import TickingNode, make_executor, step_nodes
from vtube_msgs_py.topics import (
    AGENT_NAMES_TOPIC,
    COMMAND_REQUEST_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    GO,
    HEARTBEAT_TOPIC,
    HOLD,
)

#: Period at which a command request is sent again until confirmed [s].
REQUEST_PERIOD = 0.5
#: Default heartbeat rate [Hz].
HEARTBEAT_RATE = 5.0
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


class Ctl(TickingNode):
    """The operator's node: command requests, heartbeat, and what the swarm reports."""

    def __init__(self):
        super().__init__("vtube_ctl")
        self.request_pub = self.create_publisher(String, COMMAND_REQUEST_TOPIC,
                                                 qos.COMMAND_REQUEST_QOS)
        self.heartbeat_pub = self.create_publisher(String, HEARTBEAT_TOPIC, qos.HEARTBEAT_QOS)
        self.command = None
        self.statuses = {}
        self.names: list[str] = []  # the sim's agents, if a sim runs
        self.lost: dict[str, str] = {}  # the agents the sim names dead or silent
        self.subscribe(String, COMMAND_TOPIC, self._on_command, qos.LATCHED_QOS, raw=True)
        self.subscribe(String, AGENT_NAMES_TOPIC,
                       lambda data: setattr(self, "names", decode_string(data).split(",")),
                       qos.LATCHED_QOS, raw=True)
        self.subscribe(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics,
                       qos.DIAGNOSTICS_QOS)

    def _on_command(self, data: bytes) -> None:
        try:
            self.command = decode_string(data)
        except ValueError:
            pass

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith("vtube_agent: "):
                self.statuses[status.hardware_id] = status
            elif status.name == "vtube_sim":
                values = {kv.key: kv.value for kv in status.values}
                self.lost = {
                    **{n: "dead: the sim declared it dead (silent past its lockstep "
                          "timeout)" for n in filter(None, values.get("dead", "").split(","))},
                    **{n: "silent: the sim hears no command from it"
                       for n in filter(None, values.get("silent", "").split(","))}}

    def has_relay(self) -> bool:
        return self.count_subscribers(COMMAND_REQUEST_TOPIC) > 0


def agent_line(name: str, status) -> str:
    """One line of ``status`` for an agent's last diagnostics."""
    values = {kv.key: kv.value for kv in status.values}
    level = LEVELS.get(status.level[0] if isinstance(status.level, bytes) else status.level,
                       "?")
    median = values.get("stamp_to_command_median_ms", "nan")
    p99 = values.get("stamp_to_command_p99_ms", "nan")
    return (f"{name:12} {level:5} {values.get('state', '?'):9} "
            f"q {values.get('quadrangle', '?'):>2} latency {median:>7} ms (p99 {p99})  "
            f"{status.message}")


def _spin_until(node, executor, stop, condition, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not stop and time.monotonic() < end:
        step_nodes(executor, [node], max_wait=0.02)
        if condition():
            return True
    return condition()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="vtube-ctl", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    go = sub.add_parser("go", help="let the swarm fly")
    go.add_argument("--heartbeat", action="store_true",
                    help="then keep the operator's heartbeat going until Ctrl-C")
    go.add_argument("--rate", type=float, default=HEARTBEAT_RATE,
                    help=f"heartbeat rate [Hz] (default {HEARTBEAT_RATE:g})")
    sub.add_parser("hold", help="every agent hovers where it is, until the next go")
    status = sub.add_parser("status", help="one line per agent from its diagnostics")
    for p in (go, sub.choices["hold"], status):
        p.add_argument("--timeout", type=float, default=5.0,
                       help="how long to wait for an answer [s] (default 5)")
    args = parser.parse_args(argv)
    if not args.timeout > 0 or (args.verb == "go" and not args.rate > 0):
        print(f"vtube-ctl: error: --timeout and --rate must be > 0, got {args.timeout}"
              f"{'' if args.verb != 'go' else f', {args.rate}'}", file=sys.stderr)
        return 2
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    previous = {s: signal.signal(s, lambda *_: stop.append(True))
                for s in (signal.SIGINT, signal.SIGTERM)}
    node = Ctl()
    executor = make_executor("events")
    executor.add_node(node)
    try:
        return _run(args, node, executor, stop)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)


def _run(args, node: Ctl, executor, stop) -> int:
    if args.verb == "status":
        _spin_until(node, executor, stop, lambda: False, args.timeout)
        if not node.statuses and not node.names:
            print(f"vtube-ctl: no agent reported on /diagnostics within {args.timeout:g} s",
                  file=sys.stderr)
            return 1
        print(f"swarm command: {node.command or 'none (no tube server heard)'}")
        for name in sorted({*node.statuses, *node.names}, key=natural_key):
            if name in node.lost:
                print(f"{name:12} ERROR {node.lost[name]}")
            elif name not in node.statuses:
                print(f"{name:12} STALE silent: no diagnostics within {args.timeout:g} s "
                      f"(its process may be dead)")
            else:
                print(agent_line(name, node.statuses[name]))
        return 0
    command = GO if args.verb == "go" else HOLD
    if not _spin_until(node, executor, stop, node.has_relay, args.timeout):
        print(f"vtube-ctl: error: no vtube-tube-server holds the swarm command (nobody "
              f"subscribes to {COMMAND_REQUEST_TOPIC} within {args.timeout:g} s)",
              file=sys.stderr)
        return 1
    # Sent again until confirmed: across hosts the relay is seen (its subscription
    # discovered) seconds before it has matched this publisher, and the first request was
    # seen not to arrive within the timeout. Repeating a command is harmless.
    request = encode_string(command)
    node.request_pub.publish(request)
    node.every(REQUEST_PERIOD, lambda now: node.request_pub.publish(request))
    if not _spin_until(node, executor, stop, lambda: node.command == command, args.timeout):
        print(f"vtube-ctl: error: the tube server did not confirm {command!r} within "
              f"{args.timeout:g} s", file=sys.stderr)
        return 1
    print(f"vtube-ctl: {command}: confirmed on {COMMAND_TOPIC}")
    if args.verb == "go" and args.heartbeat:
        print(f"vtube-ctl: heartbeat on {HEARTBEAT_TOPIC} at {args.rate:g} Hz until Ctrl-C")
        node.every(1.0 / args.rate, lambda now: node.heartbeat_pub.publish(
            encode_string("alive")))
        while not stop:
            step_nodes(executor, [node])
    return 0


if __name__ == "__main__":
    sys.exit(main())
