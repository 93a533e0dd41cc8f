"""Latency statistics in fixed memory: a log-binned histogram, not a growing list.

A node that runs for a day at 1500 rpm measures 4.3 million commands; keeping every sample
would take 160 MB. The histogram has 1 % wide bins from 100 ns to 100 s (2084 counters,
17 kB), so a percentile is known to ±0.5 % of its value, and the exact minimum and maximum
are kept beside it. Adding a sample is one logarithm and one increment, no allocation.
"""

from __future__ import annotations

import math
from array import array
from typing import Final

_LO_NS: Final[float] = 100.0
_RATIO: Final[float] = 1.01
_LOG_RATIO: Final[float] = math.log(_RATIO)
_BINS: Final[int] = math.ceil(math.log(1e11 / _LO_NS) / _LOG_RATIO) + 1


class LatencyHistogram:
    """Counts of latencies (ns) in 1 % bins; percentiles, min and max."""

    __slots__ = ("_counts", "count", "max_ns", "min_ns")

    def __init__(self) -> None:
        self._counts = array("q", bytes(8 * _BINS))
        self.count = 0
        self.min_ns: int | None = None
        self.max_ns: int | None = None

    def add(self, ns: int) -> None:
        """One sample, ns (≤ 100 ns and ≥ 100 s land in the end bins; min/max stay exact)."""
        i = int(math.log(ns / _LO_NS) / _LOG_RATIO) if ns > _LO_NS else 0
        self._counts[i if i < _BINS else _BINS - 1] += 1
        self.count += 1
        if self.max_ns is None or ns > self.max_ns:
            self.max_ns = ns
        if self.min_ns is None or ns < self.min_ns:
            self.min_ns = ns

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile (0…100), ns: the geometric centre of its bin, clipped to
        the exact min/max; None without samples."""
        if self.count == 0 or self.min_ns is None or self.max_ns is None:
            return None
        rank = max(1, math.ceil(q / 100.0 * self.count))
        if rank >= self.count:
            return float(self.max_ns)
        seen = 0
        for i, c in enumerate(self._counts):
            seen += c
            if seen >= rank:
                centre = _LO_NS * _RATIO ** (i + 0.5)
                return float(min(max(centre, self.min_ns), self.max_ns))
        return float(self.max_ns)

    def __len__(self) -> int:
        return self.count

    @property
    def memory_bytes(self) -> int:
        """The counters' size, bytes (fixed)."""
        return self._counts.itemsize * len(self._counts)
