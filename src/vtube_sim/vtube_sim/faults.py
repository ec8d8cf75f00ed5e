"""Faults in flight: which vehicles take commands when (pure numpy, no ROS).

Room: layer 1 simulation, shared by the batch simulator's world and the sim node's (on
both clocks). A scenario's ``faults`` (:class:`~vtube_msgs_py.scenario.Fault`) take a
vehicle's command link down from ``at`` seconds after go, for good (its agent died) or for
a while; its vehicle then acts as its failsafe says (it stops once its last command is
``cmd_timeout`` old; at once where the loop has none). The agent itself flies on, blind to
its link, as a live agent behind a dead radio does.
"""

from __future__ import annotations

import numpy as np

from vtube_msgs_py.scenario import Fault
from vtube_msgs_py.schedule import ns


class Links:
    """The vehicles' command links under the scenario's faults
    (:class:`~vtube_msgs_py.scenario.Fault`): which take commands when."""

    def __init__(self, names, faults: tuple[Fault, ...] = ()):
        index = {name: i for i, name in enumerate(names)}
        self.faults = [(index[f.agent], f) for f in faults]
        self.m = len(names)

    @classmethod
    def of(cls, scenario) -> Links:
        """The links of a scenario's agents under its faults."""
        return cls(scenario.names, scenario.faults)

    def up(self, which: np.ndarray, t: float) -> np.ndarray:
        """Of the agents ``which``, whose vehicle takes a command at ``t`` [s after go]."""
        down = np.zeros(self.m, bool)
        for i, fault in self.faults:
            down[i] |= fault.down(t)
        return ~down[which]

    def dead(self, t: float) -> np.ndarray:
        """Whose link is down for good at ``t`` [s after go] ``(M,)``."""
        out = np.zeros(self.m, bool)
        for i, fault in self.faults:
            out[i] |= fault.duration is None and fault.at <= t
        return out

    def starts_ns(self) -> list[tuple[int, int]]:
        """``(when [ns], agent)`` each fault begins, in time order."""
        return sorted((ns(fault.at), i) for i, fault in self.faults)

    def what(self, names) -> dict:
        """``{name: what happened}`` of the agents dead for good (for the summary)."""
        return {names[i]: f"its link went down for good at {fault.at:g} s"
                for i, fault in self.faults if fault.duration is None}
