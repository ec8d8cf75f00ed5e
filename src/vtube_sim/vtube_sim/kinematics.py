"""Agent kinematics and a motion-capture model (pure numpy, no ROS).

Room: layer 1 simulation models, shared by the batch simulator and the sim node.
"""

from __future__ import annotations

from collections import deque

import numpy as np


def single_integrator_step(positions: np.ndarray, velocities: np.ndarray,
                           dt: float) -> np.ndarray:
    """Forward Euler of eq. (SingleIntegral), ``p' = v``: positions ``(M, 2)`` [m],
    velocities ``(M, 2)`` [m/s], step [s]; returns new positions."""
    return positions + dt * velocities


class MocapModel:
    """What a motion capture system reports of true positions: Gaussian position noise,
    a fixed latency and random per-body dropouts.

    Args:
        noise_std: Standard deviation of the position noise per axis [m].
        latency: Age of the reported sample [s].
        dropout: Probability that a body is missing from one frame, in [0, 1).
        seed: Random seed.
    """

    def __init__(self, noise_std: float = 0.0, latency: float = 0.0, dropout: float = 0.0,
                 seed: int = 0):
        for name, value, ok in (("noise_std", noise_std, noise_std >= 0),
                                ("latency", latency, latency >= 0),
                                ("dropout", dropout, 0 <= dropout < 1)):
            if not (np.isfinite(value) and ok):
                raise ValueError(f"parameter {name}: out of range, got {value!r}")
        self.noise_std, self.latency, self.dropout = noise_std, latency, dropout
        self.rng = np.random.default_rng(seed)
        self.history = deque()

    def record(self, t: float, positions: np.ndarray) -> None:
        """Store the true positions at time t [s]."""
        self.history.append((t, np.array(positions, dtype=float)))
        while len(self.history) > 2 and self.history[1][0] <= t - self.latency:
            self.history.popleft()

    def observe(self, t: float):
        """The frame reported at time t: ``(capture_time, positions (M, 2), visible (M,))``,
        or None before the first sample old enough."""
        target = t - self.latency
        chosen = None
        for sample_t, positions in self.history:
            if sample_t <= target + 1e-12:
                chosen = (sample_t, positions)
            else:
                break
        if chosen is None:
            return None
        sample_t, positions = chosen
        noisy = positions + (self.rng.normal(0.0, self.noise_std, positions.shape)
                             if self.noise_std > 0 else 0.0)
        visible = self.rng.random(len(positions)) >= self.dropout if self.dropout > 0 else \
            np.ones(len(positions), bool)
        return sample_t, noisy, visible
