"""What vtube's nodes share: parameters declared from settings dataclasses, a node base
whose periodic work runs from the spin loop on the node's clock, the executor, and the Jazzy
``main()`` shape.

Room: ROS node glue (no maths, no message conversions). A node's parameters are the fields
of :mod:`vtube_msgs_py.settings` dataclasses (declared once, with unit and range);
:func:`declare_settings` declares each with a ``ParameterDescriptor`` (description, range,
read-only), reads it back with ``.value`` and builds the dataclass, which checks it.

**The clock seam.** A :class:`TickingNode` takes "now" from :meth:`TickingNode.now` alone:
the monotonic wall clock in a lab, simulated time when the node runs with ``use_sim_time``
(the ROS convention). Its jobs, its messages' receive times and its stamps all follow it.
Simulated time itself is ``vtube_msgs_py.sim_clock`` (:class:`SimClock`,
:class:`LockstepClock`).
"""

from __future__ import annotations

import argparse
import gc
import math
import signal
import sys
import time
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (
    InvalidHandle,
    InvalidTopicNameException,
    ParameterException,
    ParameterUninitializedException,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.expand_topic_name import expand_topic_name
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rclpy.validate_full_topic_name import validate_full_topic_name
from rclpy.validate_topic_name import validate_topic_name

from vtube_msgs_py import settings
from vtube_msgs_py.schedule import Grid
from vtube_msgs_py.sim_clock import Arrival, LockstepClock, SimClock, process_clock


def declare_settings(node, cls, defaults: dict | None = None, skip: tuple = ()):
    """Declare every field of a settings class (``vtube_msgs_py.settings``) as a read-only
    ROS parameter with a descriptor (description with unit, range) and build the class from
    the values.

    Args:
        node: The node.
        cls: A :class:`~vtube_msgs_py.settings.Settings` dataclass.
        defaults: Defaults that replace the declared ones (e.g. from a scenario file).
        skip: Fields not to declare (they keep their defaults).

    Raises:
        ValueError: ``parameter <name>: <reason>, got <value>``.
    """
    defaults = defaults or {}
    values = {}
    for f in settings.fields(cls):
        if f.name in skip:
            continue
        default = defaults.get(f.name, f.default)
        meta = f.metadata["vtube"]
        descriptor = ParameterDescriptor(description=settings.describe(f), read_only=True)
        kind = type(default)
        if meta["low"] is not None and kind is float:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(meta["low"]), to_value=float(meta["high"]), step=0.0)]
        elif meta["low"] is not None and kind is int:
            descriptor.integer_range = [IntegerRange(
                from_value=int(meta["low"]), to_value=int(meta["high"]), step=1)]
        if kind is float or default is None:
            _integer_as_float(node, f.name)
        if default is None:
            node.declare_parameter(f.name, Parameter.Type.DOUBLE, descriptor)
        elif isinstance(default, tuple):
            node.declare_parameter(f.name, list(default) or Parameter.Type.STRING_ARRAY,
                                   descriptor)
        else:
            node.declare_parameter(f.name, default, descriptor)
        try:
            value = node.get_parameter(f.name).value
        except ParameterUninitializedException:
            value = None
        values[f.name] = tuple(value) if isinstance(default, tuple) else value
        if f.name.endswith("topic") and isinstance(value, str) and value:
            _check_topic(node, f.name, value)
    try:
        return cls(**values)
    except ValueError as exc:
        raise ValueError(str(exc).replace(f"{cls.SECTION}.", "parameter ", 1)) from None


def _integer_as_float(node, name: str) -> None:
    """ROS users type ``-p max_speed:=1`` for metres and seconds: an integer given for a
    float parameter is taken as that float (its range is still checked)."""
    given = node._parameter_overrides.get(name)  # rclpy keeps the command line's here
    if given is not None and given.type_ == Parameter.Type.INTEGER:
        node._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE,
                                                    float(given.value))


def _check_topic(node, name: str, value: str) -> None:
    """A topic parameter must hold a valid ROS topic name, as the node would expand it (one
    line, not rclpy's traceback when the publisher or subscription is made)."""
    try:
        validate_topic_name(value)
        validate_full_topic_name(expand_topic_name(value, node.get_name(),
                                                   node.get_namespace()))
    except InvalidTopicNameException as exc:
        reason = str(exc).splitlines()[0].removeprefix("Invalid topic name: ").rstrip(":")
        raise ValueError(f"parameter {name}: not a valid topic name ({reason}), got "
                         f"{value!r}") from None
    except ValueError as exc:  # rcl's expansion: "topic name '...' is invalid: <why>, at ..."
        reason = str(exc).split(" is invalid: ", 1)[-1].split(", at /", 1)[0]
        raise ValueError(f"parameter {name}: not a valid topic name ({reason}), got "
                         f"{value!r}") from None


#: Longest sleep of the spin loop; bounds how long a shutdown request goes unnoticed [s].
SPIN_TIMEOUT = 0.1
#: vtube's processes turn their executor (services, parameters, the few subscriptions not
#: taken directly, such as the tube server's map) at most this often [s]: one turn cost the
#: sim with its 100 command subscriptions 1.4 ms and a container of 25 nodes 1.7 ms
#: (measured), and an ``EventsExecutor`` turn handles one event.
EXECUTOR_PERIOD = 0.05
_NEXT_TURN: dict = {}  # id(executor) -> when it turns next (pybind executors take no attributes)


class TickingNode(Node):
    """A node whose periodic work runs from the spin loop instead of rclpy timers.

    On this 2-core machine every wake-up of a Python process costs 0.1 to 0.5 ms (measured:
    an idle node with one 50 Hz rclpy timer uses 1 to 1.5 % of a core more than without it),
    and with one wake-up per message an agent receiving two 120 Hz pose topics used 7 % of a
    core, 20 agents saturating both cores. The loop (:func:`step_nodes`) instead sleeps
    until the next periodic job is due, runs every pending callback in one go, then the job:
    a handful of wake-ups per control period, whatever the message rates. Callbacks still
    only cache; jobs compute.

    Messages of the subscriptions made with :meth:`subscribe` are taken directly (as the
    executors do internally, ``handle.take_message``) until none is left: an
    ``EventsExecutor.spin_once`` costs about 30 us of CPU even when idle, and handles one
    message, so draining through it cost more than the messages' own work (measured with
    py-spy on a live run). The executor runs for everything else (services, parameters):
    in vtube's processes (``spin_node``) at most every ``EXECUTOR_PERIOD``.
    """

    #: On simulated time, a node that need not answer each instant (the recorder, the
    #: tube server, a view) takes what came this often [s, wall] instead of waking at each
    #: message: every instant of the sim wakes every process that waits for it.
    sim_turn_period = 0.0
    #: On simulated time, a node in lockstep with the sim (an agent) takes its time from
    #: the sim's counted instants (:class:`LockstepClock`), not from ``/clock``.
    lockstep = False

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        #: Each job as ``[period, job, due, grid, next instant (ns)]``.
        self._jobs: list[list[Any]] = []
        self._direct = []  # subscriptions whose messages take_all takes
        #: On simulated time (``use_sim_time``): this process's clock; else None (wall).
        self.sim_clock: SimClock | None = None
        if self.get_parameter("use_sim_time").value:
            self.sim_clock = process_clock(self.lockstep)
            self.sim_clock.attach(self)

    # ------------------------------------------------------------------ the clock seam
    def now(self) -> float:
        """Now [s]: the monotonic wall clock, or simulated time (0 before the first
        ``/clock``)."""
        if self.sim_clock is None:
            return time.monotonic()
        return self.sim_clock.seconds(self.sim_clock.now_ns or 0)

    def stamp_ns(self) -> int:
        """A header stamp for now [ns]: system time, or simulated time."""
        if self.sim_clock is None:
            return time.time_ns()
        return self.sim_clock.now_ns or 0

    def age(self, sec: int, nanosec: int) -> float:
        """How old a header stamp is now [s] (against the system clock, or simulated
        time)."""
        if self.sim_clock is None:
            return time.time() - (sec + 1e-9 * nanosec)
        return ((self.sim_clock.now_ns or 0) - (sec * 1_000_000_000 + nanosec)) * 1e-9

    def every(self, period: float, job, grid: Grid | None = None) -> list:
        """Run ``job(now)`` every ``period`` seconds [s] on the node's clock; with ``grid``
        (simulated time) exactly at its instants from now on (``_run_on_grid``). Returns the
        job's entry (for :meth:`regrid`)."""
        entry: list[Any] = [period, job, self.now() + period, None, None]
        self._jobs.append(entry)
        if grid is not None:
            self.regrid(entry, grid)
        return entry

    def regrid(self, entry: list, grid: Grid) -> None:
        """A job runs at the instants of ``grid`` from now on (simulated time)."""
        clock = self._sim()
        entry[3], entry[4] = grid, grid.first_from(clock.now_ns or 0)
        entry[2] = clock.seconds(entry[4])

    def _sim(self) -> SimClock:
        """Its simulated clock (a node on simulated time has one)."""
        if self.sim_clock is None:
            raise RuntimeError(f"{self.get_name()}: not on simulated time")
        return self.sim_clock

    def once(self, delay: float, job) -> None:
        """Run ``job(now)`` once, ``delay`` seconds from now [s]."""
        entry: list[Any] = [None, None, self.now() + delay, None, None]

        def run(now):
            self._jobs.remove(entry)
            job(now)
        entry[0], entry[1] = 0.0, run
        self._jobs.append(entry)

    @property
    def subscriptions(self):
        """The subscriptions an executor handles: not those :meth:`take_all` takes (they
        would queue an event per message in the ``EventsExecutor`` for nothing)."""
        direct = {id(sub) for sub in self.subscription_handles}
        yield from (sub for sub in super().subscriptions if id(sub) not in direct)

    def subscribe(self, msg_type, topic: str, callback, qos_profile, with_info: bool = False,
                  **kwargs):
        """``create_subscription`` whose messages :meth:`take_all` takes directly. With
        ``with_info`` the callback gets ``(msg, arrival)``, an :class:`Arrival`: when the
        middleware received it, not the later moment it is handled, and when it was
        published."""
        sub = self.create_subscription(msg_type, topic, callback, qos_profile, **kwargs)
        # Read by take_all and the lockstep clock's hand-out, which see only the
        # subscription.
        sub.vtube_with_info = with_info  # type: ignore[attr-defined]
        self._direct.append(sub)
        return sub

    def take_all(self, ready: set | None = None) -> int:
        """Run the callback of every pending message of :meth:`subscribe`'s subscriptions
        (on simulated time: hold it for :meth:`SimClock.dispatch`), or of those whose
        handles are ``ready`` (``wait_for_messages``); returns how many there were."""
        count = 0
        clock = self.sim_clock
        for sub in list(self._direct):
            if ready is not None and sub.handle.pointer not in ready:
                continue
            try:
                with sub.handle:
                    while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                        if clock is not None:
                            clock.hold(taken[1]["received_timestamp"], sub, taken[0])
                        elif sub.vtube_with_info:
                            info = taken[1]
                            sub.callback(taken[0], Arrival(1e-9 * info["received_timestamp"],
                                                           1e-9 * info["source_timestamp"]))
                        else:
                            sub.callback(taken[0])
                        count += 1
            except InvalidHandle:  # destroyed meanwhile
                self._direct.remove(sub)
        return count

    def next_due(self) -> float:
        return min((j[2] for j in self._jobs), default=math.inf)

    def run_due(self, now: float) -> None:
        for job in list(self._jobs):
            if job[3] is not None:
                self._run_on_grid(job, now)
            elif now >= job[2]:
                job[1](now)
                # Fell more than a period behind: skip ahead rather than burst.
                job[2] = job[2] + job[0] if now - job[2] < job[0] else now + job[0]

    def _run_on_grid(self, job: list, now: float) -> None:
        """A grid job runs exactly at its instants: the sim waits at each instant of an
        agent that flies. Instants it did not wait for (none of the job's agents had
        started) are passed over, never run late."""
        clock = self._sim()
        grid, now_ns = job[3], clock.now_ns or 0
        if now_ns > job[4]:
            job[4] = grid.first_from(now_ns)
        if now_ns == job[4]:
            job[1](now)
            job[4] = grid.first_from(now_ns + 1)
        job[2] = clock.seconds(job[4])

    @property
    def subscription_handles(self) -> list:
        """The handles of :meth:`subscribe`'s subscriptions (and of ``/clock``)."""
        subs = list(self._direct)
        for extra in ("_clock_subscription", "_topics_subscription"):
            if getattr(self, extra, None) is not None:
                subs.append(getattr(self, extra))
        return subs


def step_nodes(executor, nodes, max_wait: float = SPIN_TIMEOUT,
               executor_period: float = 0.0) -> None:
    """One turn of the spin loop: sleep until the earliest job is due (at most max_wait),
    run every pending callback (the executor's at most every ``executor_period`` [s]), then
    every due job."""
    ticking = [n for n in nodes if isinstance(n, TickingNode)]
    if ticking and ticking[0].sim_clock is not None:
        _step_sim(executor, ticking, max_wait, executor_period)
        return
    now = time.monotonic()
    due = min((n.next_due() for n in ticking), default=math.inf)
    wait = min(max(due - now, 0.0), max_wait)
    if wait > 0:
        time.sleep(wait)
    for n in ticking:
        n.take_all()
    turn_executor(executor, executor_period)
    now = time.monotonic()
    for n in ticking:
        n.run_due(now)


_WAIT_SETS: dict = {}  # (id(executor), ids of its subscriptions) -> WaitSet


def turn_executor(executor, period: float = EXECUTOR_PERIOD) -> None:
    """Turn the executor (services, parameters) if ``period`` [s, wall] has passed since
    its last turn."""
    wall = time.monotonic()
    if wall >= _NEXT_TURN.get(id(executor), 0.0):
        executor.spin_once(timeout_sec=0.0)
        _NEXT_TURN[id(executor)] = wall + period


def wait_for_messages(executor, nodes, timeout: float, subs: list | None = None) -> set:
    """Block until a message arrives on any of the nodes' direct subscriptions (or
    ``/clock``), or on ``subs`` if given, at most ``timeout`` [s]; returns the handles
    (``handle.pointer``) of the subscriptions that have one."""
    if subs is None:
        subs = [sub for n in nodes for sub in n.subscription_handles]
    key = (id(executor), tuple(id(sub) for sub in subs))
    wait_set = _WAIT_SETS.get(key)
    if wait_set is None:
        wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, nodes[0].context.handle)
        _WAIT_SETS[key] = wait_set
    wait_set.clear_entities()
    try:
        for sub in subs:
            wait_set.add_subscription(sub.handle)
    except InvalidHandle:
        _WAIT_SETS.pop(key, None)
        return set()
    wait_set.wait(int(timeout * 1e9))
    return set(wait_set.get_ready_entities("subscription"))


def _step_sim(executor, ticking, max_wait: float, executor_period: float) -> None:
    """One turn on simulated time: wait for a message, take everything, hand it out by the
    clock (``SimClock.dispatch``; in lockstep, the jobs due at each instant after it), then
    run the jobs due at the newest clock."""
    clock = ticking[0].sim_clock
    period = max(n.sim_turn_period for n in ticking)
    if period > 0:
        time.sleep(min(period, max_wait))
    elif isinstance(clock, LockstepClock) and not clock.instants:
        # An instant comes after what it brings: wake for it alone (what it counts but
        # has not come yet, it waits for below, on every subscription).
        wait_for_messages(executor, ticking, max_wait, [clock.subscription])
    else:
        wait_for_messages(executor, ticking, max_wait)
    for n in ticking:
        n.take_all()

    def run_due() -> None:
        if clock.now_ns is not None:
            now = clock.seconds(clock.now_ns)
            for n in ticking:
                n.run_due(now)

    if isinstance(clock, LockstepClock):
        clock.dispatch(each=run_due)  # the jobs of each instant at it
    else:
        clock.dispatch()
    turn_executor(executor, executor_period)
    run_due()


def freeze_heap() -> None:
    """Move every object alive now (modules, compiled kernels, the node) out of the garbage
    collector's reach: a full collection of a node's heap (numba, scipy, rclpy: about 130 000
    objects) takes 30 ms on an idle machine and several times that on a loaded one, a stall
    of the control loop; afterwards collections only see what the loop itself creates."""
    gc.collect()
    gc.freeze()


def make_executor(kind: str):
    """``events``: ``rclpy.experimental.EventsExecutor``, far cheaper per callback (see the
    README's measurements); ``single``: ``SingleThreadedExecutor``."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def spin_node(factory, prog: str, args=None, description: str = "",
              errors: tuple = (ValueError, OSError), parser=None) -> int:
    """Init, build the node(s), run the spin loop until Ctrl-C, SIGTERM or shutdown, clean up.

    Args:
        factory: Called with the parsed command-line options; returns a node or a list of
            nodes to spin together.
        prog: Program name for messages.
        args: Command line (default ``sys.argv``).
        description: For ``--help``.
        errors: Exceptions of construction that are the user's input: one line, exit 2
            (parameter errors from the command line always are).
        parser: An ``argparse`` parser with the program's own options; ``--executor`` is
            added to it.
    """
    parser = parser or argparse.ArgumentParser(prog=prog, description=description)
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
    nodes = []
    try:
        try:
            built = factory(opts)
            nodes = built if isinstance(built, list) else [built]
        except (*errors, ParameterException) as exc:
            print(f"{prog}: error: {exc}", file=sys.stderr)
            return 2
        executor = make_executor(opts.executor)
        for node in nodes:
            executor.add_node(node)
        freeze_heap()
        # Not executor.spin(): EventsExecutor.spin() of these Jazzy wheels (rclpy 7.1.6)
        # never runs timers and ignores signals (test_nodes.py checks our loop instead).
        turn = getattr(nodes[0], "turn", None)  # a node that drives its own loop (the sim)
        while not stop and rclpy.ok():
            if turn is not None:
                turn(executor)
            else:
                step_nodes(executor, nodes, executor_period=EXECUTOR_PERIOD)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
