"""The loop statistics' percentiles are numpy's, to the bit (the guard's horizon and the
overload slowdown come from them: a campaign run must not change)."""

from collections import deque

import numpy as np
import pytest

from vtube_agent.stats import percentiles


def test_percentiles_are_numpys_to_the_bit():
    rng = np.random.default_rng(7)
    for trial in range(3000):
        n = int(rng.integers(1, 520))
        x = rng.random(n) * 10.0 ** rng.uniform(-3, 3)
        if trial % 3 == 1:
            x = np.round(x, 2)  # ties
        elif trial % 3 == 2:
            x = 0.02 + rng.exponential(0.001, n)  # control periods
        qs = (0.0, 50.0, 90.0, 99.0, 100.0, float(rng.uniform(0.0, 100.0)))
        mine = np.array(percentiles(deque(x), qs))
        assert mine.tobytes() == np.percentile(x, qs).tobytes(), (n, qs)


def test_percentiles_refuse_an_empty_sample_and_a_bad_percentile():
    with pytest.raises(ValueError, match="empty sample"):
        percentiles([], (50.0,))
    with pytest.raises(ValueError, match="must be in \\[0, 100\\], got 101"):
        percentiles([1.0], (101,))
