"""What a motion capture system reports of true positions (pure numpy, no ROS): frames at a
fixed rate, each with Gaussian noise, per-body dropouts and a fixed latency.

Room: layer 1 simulation models, shared by the batch simulator and the sim node. One random
generator per model, seeded, so a batch run is the same for the same seed.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from vtube_msgs_py.schedule import NEVER


@dataclass(frozen=True)
class Frame:
    """One motion capture frame.

    Attributes:
        capture: When it was captured [s].
        stamp: Its header stamp, ``capture + stamp_delay`` [s].
        arrival: When it reaches the agents, ``capture + latency`` [s].
        positions: Measured positions ``(M, 2)`` [m] (true plus noise).
        visible: ``(M,)`` bodies seen in this frame.
    """

    capture: float
    stamp: float
    arrival: float
    positions: np.ndarray
    visible: np.ndarray


class MocapModel:
    """Frames of true positions, delivered after a latency.

    Args:
        noise_std: Standard deviation of the position noise per axis [m].
        latency: Capture to arrival [s].
        dropout: Probability that a body is missing from one frame, in [0, 1).
        seed: Random seed, or a ``numpy.random.Generator``.
        stamp_delay: Frames are stamped this long after capture (at most ``latency``) [s].
    """

    def __init__(self, noise_std: float = 0.0, latency: float = 0.0, dropout: float = 0.0,
                 seed=0, stamp_delay: float = 0.0):
        for name, value, ok in (("noise_std", noise_std, noise_std >= 0),
                                ("latency", latency, latency >= 0),
                                ("dropout", dropout, 0 <= dropout < 1),
                                ("stamp_delay", stamp_delay, 0 <= stamp_delay <= latency)):
            if not (np.isfinite(value) and ok):
                raise ValueError(f"sim.{name}: out of range, got {value!r}")
        self.noise_std, self.latency, self.dropout = noise_std, latency, dropout
        self.stamp_delay = stamp_delay
        self.rng = seed if isinstance(seed, np.random.Generator) else \
            np.random.default_rng(seed)
        self.pending: deque[Frame] = deque()

    def capture(self, t: float, positions: np.ndarray) -> Frame:
        """Capture the true positions ``(M, 2)`` at time t [s]; the frame is queued and
        :meth:`deliver` hands it out at ``t + latency``."""
        positions = np.asarray(positions, dtype=float)
        frame = self.schedule(t, len(positions))
        self.fill(frame, positions)
        return frame

    def schedule(self, t: float, bodies: int) -> Frame:
        """A frame captured at time t [s] whose true positions are given later, with
        :meth:`fill`, before it is delivered: its noise (held in its positions until then)
        and dropouts are drawn now, as :meth:`capture` draws them. (The batch simulator
        knows the true positions at t only once it has the commands of the agents stepped
        before t.)"""
        noise = self.rng.normal(0.0, self.noise_std, (bodies, 2)) if self.noise_std > 0 \
            else np.zeros((bodies, 2))
        visible = self.rng.random(bodies) >= self.dropout if self.dropout > 0 else \
            np.ones(bodies, bool)
        frame = Frame(t, t + self.stamp_delay, t + self.latency, noise, visible)
        self.pending.append(frame)
        return frame

    def fill(self, frame: Frame, positions: np.ndarray) -> None:
        """The true positions ``(M, 2)`` [m] of a scheduled frame: its positions become
        them plus its noise."""
        if self.noise_std > 0:
            np.add(frame.positions, positions, out=frame.positions)
        else:
            frame.positions[:] = positions

    def deliver(self, t: float) -> list[Frame]:
        """Every queued frame that has arrived by time t [s], oldest first."""
        out = []
        while self.pending and self.pending[0].arrival <= t + 1e-12:
            out.append(self.pending.popleft())
        return out


def make_mocap(loop, seed=None) -> MocapModel:
    """The motion capture model of a scenario's ``sim`` settings (``seed`` overrides the
    loop's, e.g. with a spawned generator)."""
    return MocapModel(loop.noise_std, loop.latency, loop.dropout,
                      loop.seed if seed is None else seed, loop.stamp_delay)


def arrival_ns(mocap: MocapModel, origin_ns: int = 0) -> int:
    """When the oldest queued frame arrives [ns] (``origin_ns`` plus its arrival), or a
    time that never comes."""
    if not mocap.pending:
        return NEVER
    return origin_ns + int(round(mocap.pending[0].arrival * 1e9))


def deliver_ns(mocap: MocapModel, t_ns: int, origin_ns: int = 0) -> list[Frame]:
    """Every queued frame that has arrived by ``t_ns`` [ns], counting its arrival in
    nanoseconds from ``origin_ns``, oldest first (the simulators' instants are integer
    nanoseconds)."""
    out = []
    while mocap.pending and origin_ns + int(round(mocap.pending[0].arrival * 1e9)) <= t_ns:
        out.append(mocap.pending.popleft())
    return out
