"""The values of sampled signals: over the crank segments of a stroke log, onto another
time base, and the exact median of numbers that arrive in pieces.

Sample ``y`` at the times ``t`` (linear between them); each stroke is the segment
``[a, b]`` between two crank events. :func:`value_at` interpolates at its event,
:func:`value_held` takes the last sample at or before it, :func:`segment_mean` is the
exact mean over the segment. Each segment's integral is summed from the samples it spans
alone: no running sum over the log, whose rounding grows with it (a spike of 1e20 once
made every later difference of such sums 0). A segment that touches a non-finite sample
gets NaN (nothing is bridged). :func:`resample_onto` takes a signal on its own time base
onto another (an MDF channel, a CAN signal onto the speed's); :class:`ValueCounts` and
:class:`StepMedian` give exact medians in memory bounded by the distinct values.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hil.recording.mapping import CarrySample

__all__ = [
    "StepMedian",
    "ValueCounts",
    "bad_intervals",
    "count_in_span",
    "resample_onto",
    "sample_as",
    "segment_integral",
    "segment_mean",
    "span",
    "value_at",
    "value_held",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def span(t: FloatArray, a: FloatArray, b: FloatArray) -> tuple[IntArray, IntArray]:
    """First and last sample interval that the segments [a, b] touch."""
    last = t.size - 2
    ja = np.clip(np.searchsorted(t, a, side="right") - 1, 0, last)
    jb = np.clip(np.searchsorted(t, b, side="left") - 1, 0, last)
    return ja, jb


def count_in_span(flags: NDArray[np.bool_], ja: IntArray, jb: IntArray) -> NDArray[np.int64]:
    """How many flagged sample intervals each segment touches."""
    cum = np.zeros(flags.size + 1, dtype=np.int64)
    np.cumsum(flags, out=cum[1:])
    return cum[jb + 1] - cum[ja]


def bad_intervals(y: FloatArray) -> NDArray[np.bool_]:
    """The sample intervals with a non-finite end."""
    fin = np.isfinite(y)
    return ~(fin[:-1] & fin[1:])


def value_at(t: FloatArray, y: FloatArray, b: FloatArray) -> FloatArray:
    """``y`` linearly interpolated at the times ``b`` (NaN where a neighbour is NaN)."""
    out = np.interp(b, t, y)
    _, jb = span(t, b, b)
    out[bad_intervals(y)[jb]] = np.nan
    return out


def _at(t: FloatArray, y: FloatArray, j: IntArray, x: FloatArray) -> FloatArray:
    """``y`` linear on the sample interval ``j`` (``t[j]`` … ``t[j+1]``), at ``x``."""
    h = t[j + 1] - t[j]
    out: FloatArray = y[j] + (y[j + 1] - y[j]) * ((x - t[j]) / h)
    return out


def _range_sums(x: FloatArray, lo: IntArray, hi: IntArray) -> FloatArray:
    """``x[lo:hi].sum()`` for each pair (0 where empty), each range summed on its own."""
    out = np.zeros(lo.size, dtype=np.float64)
    some = hi > lo
    if some.any():
        idx = np.empty(2 * int(np.count_nonzero(some)), dtype=np.intp)
        idx[0::2], idx[1::2] = lo[some], hi[some]
        out[some] = np.add.reduceat(np.append(x, 0.0), idx)[0::2]
    return out


def segment_integral(t: FloatArray, y: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """``∫ y dt`` over each [a, b] of the piecewise-linear ``y`` (NaN if it touches a NaN):
    the part of the sample interval at either end and the trapezoids between, summed for
    each segment from its own samples (a difference of running sums over the log would
    lose every later increment to the rounding of one large one)."""
    y0 = np.where(np.isfinite(y), y, 0.0)
    ja, jb = span(t, a, b)
    with np.errstate(over="ignore", invalid="ignore"):
        ya, yb = _at(t, y0, ja, a), _at(t, y0, jb, b)
        trapezoids = 0.5 * (y0[1:] + y0[:-1]) * np.diff(t)
        ends = 0.5 * (ya + y0[ja + 1]) * (t[ja + 1] - a) + 0.5 * (y0[jb] + yb) * (b - t[jb])
        between = _range_sums(trapezoids, ja + 1, jb)
        # within one interval (ja > jb: a == b on a sample)
        out = np.where(ja >= jb, 0.5 * (ya + yb) * (b - a), ends + between)
    out[count_in_span(bad_intervals(y), ja, jb) > 0] = np.nan
    return out


def segment_mean(t: FloatArray, y: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Time mean of the piecewise-linear ``y`` over each [a, b] (NaN if it touches a NaN)."""
    return segment_integral(t, y, a, b) / (b - a)


def value_held(t: FloatArray, y: FloatArray, b: FloatArray) -> FloatArray:
    """The last sample of ``y`` at or before each time ``b`` (zero-order hold)."""
    i = np.clip(np.searchsorted(t, b, side="right") - 1, 0, t.size - 1)
    return np.asarray(y[i], dtype=np.float64)


def sample_as(
    t: FloatArray, y: FloatArray, a: FloatArray, b: FloatArray, how: CarrySample
) -> FloatArray:
    """``y`` on the segments ``[a, b]`` as ``how`` says."""
    if how == "interpolate":
        return value_at(t, y, b)
    if how == "hold":
        return value_held(t, y, b)
    return segment_mean(t, y, a, b)


def resample_onto(
    ts: FloatArray,
    ys: FloatArray,
    tb: FloatArray,
    max_gap_samples: float,
    *,
    hold: bool = False,
) -> FloatArray:
    """A signal on its own time base, linearly interpolated onto the base ``tb``.

    With ``hold`` the last value at or before each base time is taken instead (the values
    stay the signal's own: a gear stays a whole gear). Outside the signal's span and inside
    its gaps (a step longer than ``max_gap_samples`` of its median period) the result is
    NaN: nothing is interpolated across a gap.
    """
    fin = np.isfinite(ts)  # a sample without a time (a damaged file) is none
    order = np.argsort(ts[fin], kind="stable")
    ts, ys = ts[fin][order], ys[fin][order]
    keep = np.ones(ts.size, dtype=bool)
    keep[1:] = np.diff(ts) > 0
    ts, ys = ts[keep], ys[keep]
    if ts.size == 0:
        return np.full(tb.shape, np.nan)
    if ts.size == 1:
        return np.where(tb == ts[0], ys[0], np.nan)
    if hold:
        i = np.searchsorted(ts, tb, side="right") - 1
        y = np.where((i >= 0) & (tb <= ts[-1]), ys[np.clip(i, 0, ts.size - 1)], np.nan)
    else:
        y = np.interp(tb, ts, ys, left=np.nan, right=np.nan)
    steps = np.diff(ts)
    limit = max_gap_samples * float(np.median(steps)) * (1.0 + 1e-9)
    j = np.searchsorted(ts, tb, side="right")
    inside = (j > 0) & (j < ts.size)
    jj = np.clip(j, 1, ts.size - 1)
    in_gap = inside & (steps[jj - 1] > limit) & (tb != ts[jj - 1])
    y[in_gap] = np.nan
    return y


class ValueCounts:
    """Numbers that arrive in pieces, kept as their distinct values and how often each came
    (16 bytes a distinct value): exact ranks and median in memory bounded by the distinct
    values, not by the numbers."""

    def __init__(self) -> None:
        self.values: FloatArray = np.zeros(0)
        self.counts: NDArray[np.int64] = np.zeros(0, dtype=np.int64)

    def add(self, x: FloatArray) -> None:
        """Count the numbers ``x`` too."""
        if x.size == 0:
            return
        allv = np.concatenate([self.values, x])
        allc = np.concatenate([self.counts, np.ones(x.size, dtype=np.int64)])
        v, inv = np.unique(allv, return_inverse=True)
        counts = np.zeros(v.size, dtype=np.int64)
        np.add.at(counts, inv, allc)
        self.values, self.counts = v, counts

    def at(self, rank: int) -> float:
        """The ``rank``-th smallest number counted (from 0)."""
        cum = np.cumsum(self.counts)
        return float(self.values[int(np.searchsorted(cum, rank + 1, side="left"))])

    def median(self) -> float:
        """``np.median`` of the numbers counted (NaN without any)."""
        n = int(self.counts.sum())
        if n == 0:
            return math.nan
        if n % 2:
            return self.at(n // 2)
        return float(np.mean(np.array([self.at(n // 2 - 1), self.at(n // 2)])))


class StepMedian:
    """The exact median of the time steps of a recording that arrives in pieces: the steps'
    distinct values and their counts (:class:`ValueCounts`; a logger's steps take few
    values)."""

    def __init__(self) -> None:
        self.steps = ValueCounts()
        self.last: float | None = None

    def add(self, t: FloatArray) -> None:
        """The next (increasing) sample times."""
        if t.size == 0:
            return
        tt = t if self.last is None else np.concatenate([[self.last], t])
        self.last = float(t[-1])
        with np.errstate(invalid="ignore", over="ignore"):
            self.steps.add(np.diff(tt))

    def median(self) -> float:
        """``np.median`` of all the steps (NaN without any)."""
        return self.steps.median()
