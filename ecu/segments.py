"""Segments of a stroke series: the runs of consecutive valid strokes.

A logger dropout, a stopped engine or a missing frame ends a segment; the stroke logs of
``hil import``, the replay and the identification number them the same way.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def segments_of(valid: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Number the runs of consecutive valid strokes 0, 1, …; −1 where invalid."""
    return SegmentCounter()(valid)  # the whole series as one piece


class SegmentCounter:
    """:func:`segments_of` over a series that arrives in pieces: the runs of valid strokes
    numbered over the whole series (the same numbers however it is cut). Its state is the
    last piece's final validity and the number of runs so far."""

    __slots__ = ("count", "prev")

    def __init__(self) -> None:
        self.prev = False
        self.count = 0

    def __call__(self, valid: NDArray[np.bool_]) -> NDArray[np.int64]:
        """The segment numbers of the next piece (−1 where invalid)."""
        v = np.asarray(valid, dtype=bool)
        if v.size == 0:
            return np.zeros(0, dtype=np.int64)
        starts = v & ~np.concatenate([[self.prev], v[:-1]])
        seg = np.where(v, np.cumsum(starts) - 1 + self.count, -1).astype(np.int64)
        self.count += int(np.count_nonzero(starts))
        self.prev = bool(v[-1])
        return seg
