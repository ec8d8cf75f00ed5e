"""The random schedule of a simulated loop: when each agent starts, each process's control
phase, and the random streams of the world, drawn from the loop's seed (pure numpy).

Room: layer 0, the scenario's loop. The batch simulator, the launcher and the sim node draw
the same schedule for the same seed, so a live run on the sim clock flies the batch's
flight: the same processes tick at the same instants after go, and the motion capture's
noise and dropouts are the same draws.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

#: An instant that never comes [ns].
NEVER = 2**62


def ns(seconds: float) -> int:
    """Seconds as an integer number of nanoseconds, the unit of every simulated instant
    (a ROS time's): the batch and the sim clock name an instant alike."""
    return int(round(seconds * 1e9))


class Grid(NamedTuple):
    """Instants ``origin + phase + k period``, k = 0, 1, ... [ns]: the control instants of
    an agent process on simulated time, which the agent and the sim compute alike (integer
    nanoseconds, so both name the same instant to the nanosecond)."""

    period_ns: int
    phase_ns: int
    origin_ns: int = 0

    @classmethod
    def of(cls, rate: float, phase: float = 0.0, origin_ns: int = 0) -> Grid:
        """The grid of a rate [Hz] and phase [s] from ``origin_ns``."""
        return cls(int(round(1e9 / rate)), int(round(phase * 1e9)), int(origin_ns))

    def first_from(self, t_ns: int) -> int:
        """The first instant at or after ``t_ns`` (the grid's first if ``t_ns`` is before
        it) [ns]."""
        start = self.origin_ns + self.phase_ns
        if t_ns <= start:
            return start
        return start + -(-(t_ns - start) // self.period_ns) * self.period_ns


@dataclass
class Schedule:
    """A loop's draws for ``M`` agents.

    Attributes:
        start: ``(M,)`` when each agent starts after go [s] (``start_spread``).
        host: ``(M,)`` the process of each agent (``agents_per_process`` a process).
        phase: ``(M,)`` the control phase of each agent's process, in ``[0, period)`` [s].
        mocap: The motion capture model's random stream.
        stalls: The stalls' stream (batch only).
        bursts: The late link's stream (batch only).
    """

    start: np.ndarray
    host: np.ndarray
    phase: np.ndarray
    mocap: np.random.Generator
    stalls: np.random.Generator
    bursts: np.random.Generator


def draw_schedule(loop, m: int, control_rate: float | None = None,
                  agents_per_process: int | None = None) -> Schedule:
    """The schedule of ``m`` agents under a loop (``LoopSettings``); ``control_rate`` [Hz]
    and ``agents_per_process`` default to the loop's. Without a control rate every phase
    is 0 (the ideal loop steps at every integration step)."""
    rate = loop.control_rate if control_rate is None else control_rate
    size = loop.agents_per_process if agents_per_process is None else agents_per_process
    rng = np.random.default_rng(loop.seed)
    start_rng, phase_rng, mocap_rng, stall_rng, burst_rng = rng.spawn(5)
    start = start_rng.uniform(0.0, loop.start_spread, m) if loop.start_spread else np.zeros(m)
    host = np.arange(m) // size
    processes = 1 if loop.common_phase else host[-1] + 1
    phase = np.resize(phase_rng.uniform(0.0, 1.0 / rate, processes), host[-1] + 1)[host] \
        if rate else np.zeros(m)
    return Schedule(start, host, phase, mocap_rng, stall_rng, burst_rng)
