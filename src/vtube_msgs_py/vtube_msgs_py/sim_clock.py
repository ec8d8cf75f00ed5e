"""Simulated time in a process: the clock seam's sim side (ROS node glue, no maths).

Room: ROS node glue, beside ``vtube_msgs_py.node_support``, whose :class:`TickingNode`
takes "now" from one of these when it runs with ``use_sim_time``. The sim publishes what an
instant brings, then the instant. A node that only watches (recorder, views) times each
message by the first ``/clock`` received after it (:class:`SimClock`); an agent, in
lockstep with the sim, by the sim's counted instants, so that it hands out exactly what
came before each instant (:class:`LockstepClock`). One clock per process
(:func:`process_clock`).
"""

from __future__ import annotations

import time
from collections import deque
from typing import NamedTuple

import numpy as np
from rclpy.exceptions import InvalidHandle
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String, UInt64MultiArray

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_clock, decode_string, decode_uint64_array
from vtube_msgs_py.topics import CLOCK_TOPIC, POSES_TOPIC, SIM_INSTANT_TOPIC, SIM_TOPICS_TOPIC


class Arrival(NamedTuple):
    """When the middleware received a message, and when its publisher published it
    (wall clock [s]; on one host one clock, across hosts as synchronised as the clocks).
    On simulated time both are the simulated instant the message is attributed to."""

    received: float
    sent: float


class SimClock:
    """Simulated time of one process, from ``/clock`` (one per process: every
    :class:`TickingNode` with ``use_sim_time`` of the process shares it).

    Messages taken before the clock message that follows them are held, then handed to
    their callbacks at that clock's time (:meth:`dispatch`)."""

    def __init__(self):
        self.now_ns: int | None = None  # None: no clock yet (no job runs)
        #: Where the nodes' "now" counts from [ns]: 0, or the start of a flight (a
        #: simulated run's go), so that an agent's times are the batch simulator's to the
        #: bit (both count integer nanoseconds from go).
        self.origin_ns = 0
        self.nodes: list = []
        self.subscription = None
        self.held: list[tuple[int, int, object, object]] = []  # rx [ns], seq, sub, msg
        self.seq = 0
        #: Called with each clock time taken [ns], before what it brought is handed out.
        self.listeners: list = []

    def attach(self, node) -> None:
        self.nodes.append(node)
        if self.subscription is None:
            self.subscription = node.create_subscription(Clock, CLOCK_TOPIC, lambda _: None,
                                                         qos.CLOCK_QOS, raw=True)
            node._clock_subscription = self.subscription

    def set_origin(self, origin_ns: int) -> None:
        """The nodes' "now" counts from ``origin_ns`` from now on (their jobs keep their
        instants)."""
        shift = (origin_ns - self.origin_ns) * 1e-9
        self.origin_ns = origin_ns
        for node in self.nodes:
            for job in node._jobs:
                if job[3] is not None:
                    job[2] = (job[4] - origin_ns) * 1e-9
                else:
                    job[2] -= shift

    def seconds(self, t_ns: int) -> float:
        """An instant [ns] as the nodes' "now" [s]."""
        return (t_ns - self.origin_ns) * 1e-9

    def hold(self, received_ns: int, sub, msg) -> None:
        """A message taken, received at ``received_ns`` [ns, wall], to hand out later."""
        self.held.append((received_ns, self.seq, sub, msg))
        self.seq += 1

    def dispatch(self) -> None:
        """Take every clock message; hand each held message to its callback at the time of
        the first clock message received after it; tell the listeners each time."""
        sub = self.subscription
        if sub is None:
            return
        clocks = []
        try:
            with sub.handle:
                while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                    clocks.append((taken[1]["received_timestamp"], decode_clock(taken[0])))
        except InvalidHandle:
            return
        if not clocks:
            return
        self.held.sort(key=lambda h: (h[0], h[1]))
        for received, t_ns in clocks:
            k = 0
            while k < len(self.held) and self.held[k][0] <= received:
                k += 1
            ready, self.held = self.held[:k], self.held[k:]
            if self.now_ns is None or t_ns > self.now_ns:
                self.now_ns = t_ns
            for listener in self.listeners:
                listener(t_ns)
            _hand_out([(h[2], h[3]) for h in ready], self.seconds(self.now_ns))

    def flush(self) -> None:
        """Hand out every held message now (a node that stops: nothing taken is lost)."""
        self.dispatch()
        held, self.held = sorted(self.held, key=lambda h: (h[0], h[1])), []
        _hand_out([(h[2], h[3]) for h in held], self.seconds(self.now_ns or 0))


def _hand_out(messages: list, now: float) -> None:
    """Run the callbacks of ``(subscription, message)`` pairs, received at ``now`` [s,
    simulated]."""
    for sub, msg in messages:
        if sub.vtube_with_info:
            sub.callback(msg, Arrival(now, now))
        else:
            sub.callback(msg)


class LockstepClock(SimClock):
    """Simulated time of an agent process, from the sim's instants
    (``/vtube/sim_instant``): each says how many messages the sim has published so far on
    each counted topic (``/vtube/sim_topics``), so the k-th message of a topic belongs to
    the first instant whose count reaches k. An instant is handed out once every message
    it counts has arrived (a message the middleware delivers after a later instant waits
    for it, the instant too); messages of other topics go out at the latest instant.

    What was published before the process first heard the sim (its subscriptions were not
    matched yet) never comes: the first instant's counts are the baseline, and a count that
    is still short :data:`COUNT_SLACK` later is taken as lost (a warning line)."""

    def __init__(self):
        super().__init__()
        self.instants: deque = deque()  # (t [ns], go [ns], counts), oldest first
        self.slots: dict[str, int] | None = None  # counted topic -> index in counts
        self.queues: dict = {}  # id(sub) -> (sub, deque of messages) of counted topics
        self.loose: list = []  # (sub, msg) of the other topics
        self.baseline: np.ndarray | None = None
        self.given: dict = {}  # id(sub) -> messages handed out since the baseline
        self.short_since: float | None = None  # [wall] since the first instant is short
        self.go_ns = 0

    def attach(self, node) -> None:
        self.nodes.append(node)
        if self.subscription is None:
            self.subscription = node.create_subscription(
                UInt64MultiArray, SIM_INSTANT_TOPIC, lambda _: None, qos.CLOCK_QOS, raw=True)
            self.topics_subscription = node.create_subscription(
                String, SIM_TOPICS_TOPIC, lambda _: None, qos.LATCHED_QOS, raw=True)
            node._clock_subscription = self.subscription
            node._topics_subscription = self.topics_subscription

    def hold(self, received_ns: int, sub, msg) -> None:
        entry = self.queues.get(id(sub))
        if entry is None and (self.slots is None or _topic(sub) in self.slots):
            entry = self.queues.setdefault(id(sub), (sub, deque()))
        if entry is None:
            self.loose.append((sub, msg))
        else:
            entry[1].append(msg)

    def dispatch(self, each=None) -> None:
        """Hand out every instant whose messages have all come, in order, calling
        ``each()`` after each (a process runs the jobs due at each instant, not only at the
        newest: the sim may hand out a later instant before this one is answered)."""
        sub = self.subscription
        if sub is None:
            return
        try:
            with self.topics_subscription.handle:
                while (taken := self.topics_subscription.handle.take_message(
                        String, True)) is not None:
                    names = decode_string(taken[0]).split(",")
                    self.slots = {n: k for k, n in enumerate(names)}
            with sub.handle:
                while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                    values = decode_uint64_array(taken[0])
                    self.instants.append((int(values[0]), int(values[1]), values[2:]))
        except InvalidHandle:
            return
        if self.slots is None:
            return
        for key, (s, queue) in list(self.queues.items()):  # known now: not counted
            if _topic(s) not in self.slots:
                self.loose.extend((s, m) for m in queue)
                del self.queues[key]
        while self.instants:
            t_ns, go_ns, counts = self.instants[0]
            if self.baseline is None:  # what came before was published before it
                self.baseline = counts.copy()
                for _, queue in self.queues.values():
                    queue.clear()
            due = {}
            for key, (s, queue) in self.queues.items():
                slot = self.slots[_topic(s)]
                need = int(counts[slot] - self.baseline[slot]) - self.given.get(key, 0)
                if len(queue) < need:
                    if self.short_since is not None and \
                            time.monotonic() - self.short_since > COUNT_SLACK:
                        self.baseline[slot] += need - len(queue)  # lost on the way
                        self.nodes[0].get_logger().warning(
                            f"{need - len(queue)} message(s) of {_topic(s)} counted at "
                            f"t = {t_ns * 1e-9:.3f} s never came (lost, or published "
                            f"before this process heard the sim): going on without them")
                        need = len(queue)
                due[key] = max(need, 0)
            if any(len(self.queues[k][1]) < n for k, n in due.items()):
                if self.short_since is None:
                    self.short_since = time.monotonic()
                break
            self.short_since = None
            self.instants.popleft()
            if self.now_ns is None or t_ns > self.now_ns:
                self.now_ns = t_ns
            self.go_ns = go_ns
            for listener in self.listeners:
                listener(t_ns)
            now = self.seconds(self.now_ns)
            # Own poses before the swarm's frames, as the batch hands them out.
            for key in sorted(due, key=lambda k: _topic(self.queues[k][0]) == POSES_TOPIC):
                s, queue = self.queues[key]
                ready = [queue.popleft() for _ in range(due[key])]
                self.given[key] = self.given.get(key, 0) + due[key]
                _hand_out([(s, m) for m in ready], now)
            self._hand_out_loose()
            if each is not None:
                each()
        if self.now_ns is not None:
            self._hand_out_loose()

    def _hand_out_loose(self) -> None:
        loose, self.loose = self.loose, []
        _hand_out(loose, self.seconds(self.now_ns or 0))

    def flush(self) -> None:
        self.dispatch()
        for s, queue in self.queues.values():
            _hand_out([(s, m) for m in queue], self.seconds(self.now_ns or 0))
            queue.clear()
        self._hand_out_loose()


def _topic(sub) -> str:
    """A subscription's topic name (rclpy asks rcl each time: kept on the object)."""
    name = getattr(sub, "vtube_topic", None)
    if name is None:
        name = sub.vtube_topic = sub.topic_name
    return name


#: An instant's messages that have not all come this long after it [s, wall] are lost.
COUNT_SLACK = 2.0

_SIM_CLOCK: SimClock | None = None


def process_clock(lockstep: bool = False) -> SimClock:
    """This process's :class:`SimClock` (a :class:`LockstepClock` for agents)."""
    global _SIM_CLOCK
    if _SIM_CLOCK is None:
        _SIM_CLOCK = LockstepClock() if lockstep else SimClock()
    return _SIM_CLOCK


__all__ = ["COUNT_SLACK", "Arrival", "LockstepClock", "SimClock", "process_clock"]
