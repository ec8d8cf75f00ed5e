"""An agent's flight log: what it believed and did at each control step, kept in memory
and written to one ``.npz`` file when its node stops (numpy only, no ROS).

Room: node support (layer 3). The bag holds what the world did (ground truth, poses,
commands); it cannot say what an agent believed when it chose a command. A run that came
within ``2 r_s`` on a saturated machine (docs/speed.md, a saturated machine) needed
exactly that: its own estimate, the smallest gap to a neighbour the guard saw, the
horizon it guarded for, and how long its host took between steps. ``vtube-launch
--flight-log`` gives every agent ``flight_log: DIR/logs/<name>.flightlog.npz``.

The file: ``columns`` (the names of :data:`COLUMNS`), ``data`` ``(K, len(COLUMNS))``, the
last :data:`ROWS` steps, oldest first; ``name``; ``clock_offset`` [s], wall clock minus the
steps' monotonic clock (add it to ``t`` to compare with a bag's stamps).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

#: What each row holds, in order. ``t``: the step's instant (monotonic clock) [s];
#: ``period``: since the previous step [s]; ``pose_age``: of the newest own pose [s];
#: ``x``, ``y``: the agent's own position estimate [m]; ``uncertainty`` of it [m];
#: ``vx``, ``vy``: the command, tube frame [m/s]; ``guarded``: how much the guard took off
#: [m/s]; ``horizon``: the guard's horizon [s]; ``gap``: the smallest gap to a neighbour
#: the guard saw, ``|p_i - p_j| - 2 r_s - e_i - e_j`` [m]; ``neighbours``; ``quadrangle``.
COLUMNS = ("t", "period", "pose_age", "x", "y", "uncertainty", "vx", "vy", "guarded",
           "horizon", "gap", "neighbours", "quadrangle")
#: Steps kept: three minutes at 50 Hz (about 1 MB an agent).
ROWS = 9000


class FlightLog:
    """A ring of the last :data:`ROWS` steps of one agent.

    Args:
        path: Where :meth:`save` writes (``.npz``).
        name: The agent's name.
    """

    def __init__(self, path: str | Path, name: str):
        self.path, self.name = Path(path), name
        self._data = np.full((ROWS, len(COLUMNS)), np.nan)
        self._count = 0
        self._last = math.nan

    def add(self, now: float, step) -> None:
        """One control step (an ``AgentCore`` Step) computed at ``now`` [s]."""
        row = self._data[self._count % ROWS]
        estimate = step.estimate
        row[:] = (now, now - self._last,
                  math.nan if step.pose_age is None else step.pose_age,
                  math.nan if estimate is None else estimate[0],
                  math.nan if estimate is None else estimate[1],
                  step.uncertainty, step.velocity[0], step.velocity[1], step.guarded,
                  step.horizon, step.gap, step.neighbours, step.quadrangle)
        self._last = now
        self._count += 1

    def rows(self) -> np.ndarray:
        """The steps kept, oldest first ``(K, len(COLUMNS))``."""
        if self._count <= ROWS:
            return self._data[:self._count].copy()
        start = self._count % ROWS
        return np.vstack([self._data[start:], self._data[:start]])

    def save(self) -> Path:
        """Write the file (atomically: a partial file never takes its name).

        Raises:
            OSError: the folder cannot be written.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        partial = self.path.with_name(self.path.name + ".partial")
        with open(partial, "wb") as f:
            np.savez(f, columns=np.array(COLUMNS), data=self.rows(), name=self.name,
                     clock_offset=time.time() - time.monotonic())
        os.replace(partial, self.path)
        return self.path


def load(path: str | Path) -> dict[str, np.ndarray]:
    """A flight log as ``{column: (K,) array}``, plus ``name`` and ``clock_offset``."""
    with np.load(path) as f:
        out = {str(c): f["data"][:, k] for k, c in enumerate(f["columns"])}
        out["name"], out["clock_offset"] = str(f["name"]), float(f["clock_offset"])
    return out
