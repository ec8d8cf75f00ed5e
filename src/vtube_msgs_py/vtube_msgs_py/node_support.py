"""What vtube's nodes share: parameters declared from one table, the executor, and the
Jazzy ``main()`` shape.

Room: ROS node glue (no maths, no message conversions). Nodes list their parameters once
as :class:`Param` rows; :func:`declare` declares each with a ``ParameterDescriptor``
(description, range, read-only) and reads them back with ``.value``.
"""

from __future__ import annotations

import argparse
import signal
import sys
from dataclasses import dataclass

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args


@dataclass(frozen=True)
class Param:
    """One parameter: name, default (its type is the parameter's type), description with
    units, optional inclusive range, read-only flag."""

    name: str
    default: object
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = True


def declare(node, params: list[Param]) -> dict:
    """Declare every parameter on ``node`` and return ``{name: value}``."""
    for p in params:
        descriptor = ParameterDescriptor(description=p.description, read_only=p.read_only)
        if p.low is not None and isinstance(p.default, float):
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(p.low), to_value=float(p.high), step=0.0)]
        elif p.low is not None and isinstance(p.default, int):
            descriptor.integer_range = [IntegerRange(
                from_value=int(p.low), to_value=int(p.high), step=1)]
        node.declare_parameter(p.name, p.default, descriptor)
    return {p.name: node.get_parameter(p.name).value for p in params}


#: Longest wait of one spin_once; bounds how long a shutdown request goes unnoticed [s].
SPIN_TIMEOUT = 0.1


def make_executor(kind: str):
    """``events``: ``rclpy.experimental.EventsExecutor``, far cheaper per callback (see the
    README's measurements); ``single``: ``SingleThreadedExecutor``."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def spin_node(factory, prog: str, args=None, description: str = "",
              errors: tuple = (ValueError, OSError)) -> int:
    """Init, build the node, spin until Ctrl-C or shutdown, clean up.

    A node whose construction raises one of ``errors`` or a parameter error (a bad value on
    the command line) prints one line naming it and returns 2.
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--executor", choices=("events", "single"), default="events",
                        help="rclpy executor (default: events)")
    argv = sys.argv if args is None else list(args)
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    # Our own SIGINT/SIGTERM handlers: they only ask the loop to stop, so no callback ever
    # runs against a context that a signal already shut down.
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    previous = {s: signal.signal(s, lambda *_: stop.append(True))
                for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        try:
            node = factory()
        except (*errors, ParameterException) as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        executor = make_executor(opts.executor)
        executor.add_node(node)
        # EventsExecutor.spin() of these Jazzy wheels (rclpy 7.1.6) never runs timers and
        # ignores signals; spin_once in a loop does both (test_node_support.py).
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
