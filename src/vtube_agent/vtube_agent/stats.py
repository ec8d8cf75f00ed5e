"""Percentiles of an agent's loop statistics (pure numpy, no ROS).

Room: layer 1 helper. An agent measures its control periods (the guard's horizon and the
overload slowdown come from their 90th and 99th percentiles, ten times a second) and its
node reports periods and latencies once a second. ``np.percentile`` takes about 100 us a
call on these 2-core machines whatever the sample's size (its general path: axes, methods,
NaNs), and a container of 25 agents made 250 such calls a second: a tenth of its CPU
(py-spy of a live 100-agent flight). :func:`percentiles` gives numpy's numbers to the bit
(its default ``linear`` method) from one sort.
"""

from __future__ import annotations

import math

import numpy as np


def percentiles(values, qs) -> list[float]:
    """``np.percentile(values, qs)`` of a non-empty 1-D sample, to the bit.

    Args:
        values: The sample (any iterable of floats, e.g. a deque).
        qs: Percentiles in [0, 100].

    Raises:
        ValueError: an empty sample, or a percentile outside [0, 100].
    """
    ordered = np.sort(np.fromiter(values, dtype=float))
    n = len(ordered)
    if n == 0:
        raise ValueError("percentiles of an empty sample")
    out = []
    for q in qs:
        if not 0.0 <= q <= 100.0:
            raise ValueError(f"percentile: must be in [0, 100], got {q!r}")
        # numpy's linear method: the virtual index (n - 1) q, and its _lerp.
        index = (n - 1) * (q / 100)
        if index >= n - 1:
            out.append(float(ordered[-1]))
            continue
        below = math.floor(index)
        gamma = index - below
        a, b = float(ordered[below]), float(ordered[below + 1])
        diff = b - a
        out.append(b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma)
    return out
