"""How one agent's control loop keeps time: its periods, how late its commands leave, and
what follows from them (the guard's horizon, the overload slowdown).

Room: layer 1, no ROS. :class:`LoopTiming` is fed by the agent's step (``tick``) and by its
node when a command is published (``sent``); the node's diagnostics report the same
windows.
"""

from __future__ import annotations

from collections import deque

from vtube_agent.stats import percentiles

#: The guard's horizon is the longest of the nominal control period and this quantile of
#: the last PERIOD_WINDOW measured periods: on a loaded machine a period runs long, and the
#: command is held that long; plus this quantile of how late the last commands were
#: published after their step.
PERIOD_QUANTILE, PERIOD_WINDOW = 99.0, 250
#: A process that falls behind slows its agents: while the measured periods' 90th
#: percentile exceeds this many nominal periods (an overload: a tenth of the periods long;
#: a rarer stall is what the guard's horizon, their 99th percentile, covers), an agent's
#: speed limit is scaled by ``OVERLOAD_SLACK * nominal / p90``, so that an overloaded host
#: turns into slowness, not contact. Tried, and why not: the median (100 agents on 2 cores
#: came within 0.977 x 2 r_s); the 99th percentile (passing stalls slowed agents to a
#: crawl).
OVERLOAD_SLACK, OVERLOAD_QUANTILE = 2.0, 90.0
#: The percentiles are refreshed every this many steps (they cost more than a step's rest).
REFRESH = 10


class LoopTiming:
    """The measured timing of one agent's loop.

    Args:
        nominal: The nominal control period [s].
        window: How many periods and publish lags the percentiles cover.
    """

    def __init__(self, nominal: float, window: int = PERIOD_WINDOW):
        self.nominal = float(nominal)
        self.periods: deque[float] = deque(maxlen=window)  # between the steps [s]
        #: How long after its step each command was published [s].
        self.lags: deque[float] = deque(maxlen=window)
        self.last: float | None = None  # when the last step was taken [s]
        self.steps = 0
        self.horizon = self.nominal  # PERIOD_QUANTILE of the periods, at least nominal [s]
        self.typical = self.nominal  # OVERLOAD_QUANTILE of the periods, at least nominal [s]
        self.publish_lag = 0.0  # PERIOD_QUANTILE of the lags [s]

    def tick(self, now: float) -> None:
        """A step is taken at ``now`` [s]."""
        if self.last is not None:
            self.periods.append(now - self.last)
        self.last = now
        self.steps += 1
        if self.steps % REFRESH == 0:
            typical, p99 = percentiles(self.periods, (OVERLOAD_QUANTILE, PERIOD_QUANTILE))
            self.horizon = max(self.nominal, float(p99))
            self.typical = max(self.nominal, float(typical))
            if self.lags:
                self.publish_lag = float(percentiles(self.lags, (PERIOD_QUANTILE,))[0])

    def sent(self, at: float) -> None:
        """The last step's command was published at ``at`` [s]."""
        if self.last is not None:
            self.lags.append(max(0.0, at - self.last))

    def guard_horizon(self, command_timeout: float) -> float:
        """How long the guard takes the next command to act [s]: the longest of the
        measured periods (:attr:`horizon`), the last one and the vehicle's
        ``command_timeout`` [s], plus how late commands recently left (:attr:`publish_lag`,
        or the last one if later). The last ones count at once: when a host starts to
        starve (at go, every agent starts computing), the percentiles lag behind."""
        periods, lags = self.periods, self.lags
        return max(self.horizon, periods[-1] if periods else 0.0, command_timeout) + \
            max(self.publish_lag, lags[-1] if lags else 0.0)

    def speed_scale(self) -> float:
        """The factor on the speed limit while the loop falls behind (see
        :data:`OVERLOAD_SLACK`)."""
        return min(1.0, OVERLOAD_SLACK * self.nominal / self.typical)


__all__ = ["OVERLOAD_QUANTILE", "OVERLOAD_SLACK", "PERIOD_QUANTILE", "PERIOD_WINDOW",
           "LoopTiming"]
