"""Per-stroke series kept as numpy columns, not as Python objects.

A Python float in a list costs 32 bytes (the object and its pointer), a value of a float64
column 8. A loop that runs once per stroke appends each stroke's values to short plain lists
(``list.append`` is the cheapest store of an interpreted loop) and moves them into the
columns every few thousand strokes (:meth:`StrokeColumns.flush`), so a run of n strokes
keeps 8 bytes per float value and stroke (1 per bool), and the lists never hold more than
one chunk.

Examples
--------
>>> cols = StrokeColumns({"torque": float, "limited": bool}, capacity=2)
>>> for k in range(5):
...     cols.buffers["torque"].append(0.5 * k)
...     cols.buffers["limited"].append(k == 3)
...     if k % 2:
...         cols.flush()
>>> out = cols.arrays()
>>> out["torque"].tolist(), out["limited"].tolist()
([0.0, 0.5, 1.0, 1.5, 2.0], [False, False, False, True, False])
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, Final

import numpy as np
from numpy.typing import DTypeLike, NDArray

CHUNK_STROKES: Final[int] = 4096
"""Strokes a loop buffers as Python values before it flushes them into the columns."""


class StrokeColumns:
    """Named per-stroke columns, filled from per-stroke buffers.

    Parameters
    ----------
    dtypes : mapping of str to dtype
        The columns and their numpy dtypes.
    capacity : int
        Rows allocated at first: the run's length when it is known (the columns then never
        move); a column that fills up is grown to twice its size.

    Attributes
    ----------
    buffers : dict of str to list
        Where the loop appends each stroke's values; every buffer holds the same strokes.
    """

    def __init__(self, dtypes: Mapping[str, DTypeLike], capacity: int = CHUNK_STROKES) -> None:
        self._columns: dict[str, NDArray[Any]] = {
            name: np.empty(max(capacity, 1), dtype=dt) for name, dt in dtypes.items()
        }
        self.buffers: dict[str, list[Any]] = {name: [] for name in dtypes}
        self.rows = 0

    def flush(self) -> None:
        """Move the buffered strokes into the columns (the buffers are emptied)."""
        start = self.rows
        added = 0
        for name, buf in self.buffers.items():
            if not buf:
                continue
            added = len(buf)
            col = self._columns[name]
            if start + added > col.size:
                grown = np.empty(max(2 * col.size, start + added), dtype=col.dtype)
                grown[:start] = col[:start]
                self._columns[name] = col = grown
            col[start : start + added] = buf
            buf.clear()
        self.rows = start + added

    def arrays(self) -> dict[str, NDArray[Any]]:
        """Every column over the strokes appended so far (after a :meth:`flush`)."""
        self.flush()
        return {name: col[: self.rows] for name, col in self._columns.items()}


class StrokeCodes(Mapping[int, int]):
    """Small codes (0…127, e.g. a mode) by stroke index, one byte a stroke: a mapping from
    stroke to code in which a stroke never set is absent (where a dict would cost some
    hundred bytes an entry)."""

    def __init__(self, capacity: int = CHUNK_STROKES) -> None:
        self._codes = np.full(max(capacity, 1), -1, dtype=np.int8)

    def __setitem__(self, k: int, code: int) -> None:
        if not (k >= 0 and 0 <= code <= 127):
            raise ValueError(f"stroke {k}, code {code}: expected k ≥ 0 and a code 0…127")
        if k >= self._codes.size:
            grown = np.full(max(2 * self._codes.size, k + 1), -1, dtype=np.int8)
            grown[: self._codes.size] = self._codes
            self._codes = grown
        self._codes[k] = code

    def __getitem__(self, k: int) -> int:
        code = int(self._codes[k]) if 0 <= k < self._codes.size else -1
        if code < 0:
            raise KeyError(k)
        return code

    def __iter__(self) -> Iterator[int]:
        return iter(np.flatnonzero(self._codes >= 0).tolist())

    def __len__(self) -> int:
        return int(np.count_nonzero(self._codes >= 0))
