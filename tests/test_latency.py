"""The latency histogram against numpy's percentiles on the same samples (the oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from ecu.node.latency import LatencyHistogram


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_percentiles_within_the_bin_width(seed: int):
    rng = np.random.default_rng(seed)
    samples = np.exp(rng.normal(np.log(40_000), 0.6, 50_000)).astype(int)  # ~40 µs, lognormal
    h = LatencyHistogram()
    for s in samples:
        h.add(int(s))
    assert h.count == samples.size
    assert h.max_ns == samples.max() and h.min_ns == samples.min()
    for q in (1, 50, 90, 99, 99.9):
        exact = np.percentile(samples, q, method="inverted_cdf")
        got = h.percentile(q)
        assert got is not None and abs(got / exact - 1) < 0.011, q  # one 1 % bin


def test_memory_is_fixed_and_extremes_are_kept():
    h = LatencyHistogram()
    size = h.memory_bytes
    for ns in (1, 50, 10**12, 123_456):
        h.add(ns)
    assert h.memory_bytes == size < 20_000
    assert h.min_ns == 1 and h.max_ns == 10**12
    assert h.percentile(100) == 10**12 and h.percentile(0) is not None
    assert LatencyHistogram().percentile(50) is None
