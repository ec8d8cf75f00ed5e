"""Array plumbing of the control step (pure numpy, no ROS).

Room: layer 1, beside the maths. A host or the batch simulator steps agents thousands of
times a second, a few rows at a time, where numpy's general entry points
(``np.broadcast_to``, ``np.all``) cost more than the arithmetic they wrap. These give the
same arrays for the cases the step meets, and fall back to the general path otherwise.
"""

from __future__ import annotations

import numpy as np


def per_row(value, rows: int) -> np.ndarray:
    """``(rows,)`` contiguous float64 array from a scalar or an array of that shape
    (``np.ascontiguousarray(np.broadcast_to(value, (rows,)))``, the same values; callers
    read it, never write it)."""
    if type(value) is np.ndarray and value.shape == (rows,) and \
            value.dtype == np.float64 and value.flags.c_contiguous:
        return value
    if isinstance(value, (float, int, np.floating, np.integer)):
        return np.full(rows, float(value))
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float), (rows,)))
