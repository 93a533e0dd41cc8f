"""Segments of a stroke series: the runs of consecutive valid strokes.

A logger dropout, a stopped engine or a missing frame ends a segment; the stroke logs of
``hil import``, the replay and the identification number them the same way.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def segments_of(valid: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Number the runs of consecutive valid strokes 0, 1, …; −1 where invalid."""
    v = np.asarray(valid, dtype=bool)
    starts = v & ~np.concatenate([[False], v[:-1]])
    seg = np.cumsum(starts) - 1
    return np.where(v, seg, -1).astype(np.int64)
