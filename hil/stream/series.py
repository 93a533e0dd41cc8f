"""``hil replay --series``: one row per stroke, written chunk by chunk (Parquet or CSV).

The columns (docs/reference/contracts.md): ``k``, ``t_s``, ``segment``, ``valid``, ``rpm``,
``air_mg``, ``torque_nm`` (the log's), ``equivalent_input_mg`` (G̃_nom⁻¹·T),
``disturbance_mg`` (d̂), ``air_delayed_mg`` (u[k−d]), then the log's extra channels.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from ecu.extras import require
from ecu.strokelog import arrow_array, system_allocator
from hil.stream.chunks import StrokeChunk
from hil.stream.observer import ChunkResult


def series_columns(chunk: StrokeChunk, res: ChunkResult) -> dict[str, NDArray[Any]]:
    """The columns of ``--series`` for the strokes of a chunk and the observer's result."""
    cols: dict[str, NDArray[Any]] = {
        "k": chunk.k,
        "t_s": chunk.t_s,
        "segment": chunk.segment,
        "valid": chunk.valid,
        "rpm": chunk.rpm,
        "air_mg": chunk.air,
        "torque_nm": chunk.torque,
        "equivalent_input_mg": res.equivalent_input,
        "disturbance_mg": res.disturbance,
        "air_delayed_mg": res.air_delayed,
    }
    for name, col in chunk.extra.items():
        cols.setdefault(name, col)
    return cols


def _cells(col: NDArray[Any]) -> list[str]:
    """A column as CSV cells, as pandas writes them: floats at full precision, NaN empty."""
    if col.dtype.kind == "f":
        return ["" if math.isnan(x) else repr(x) for x in col.tolist()]
    return [str(x) for x in col.tolist()]


class SeriesWriter:
    """A sink of :func:`hil.stream.replay_source` that writes the series as it comes: one
    Parquet row group per chunk, or CSV rows (by the suffix of ``path``). :meth:`close` it;
    the file is written to ``path`` directly: the caller stages it (:func:`ecu.io.stage`)
    and hands it over (:meth:`move_to`) or removes it.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.csv = self.path.suffix.lower() != ".parquet"
        self._writer: Any = None
        self._text: IO[str] | None = None
        self._pa: Any = None
        if not self.csv:  # no pyarrow: one line, before any work
            system_allocator()
            self._pa = require("pyarrow", "tables", "--series FILE.parquet")

    def __call__(self, chunk: StrokeChunk, res: ChunkResult) -> None:
        cols = series_columns(chunk, res)
        if self.csv:
            self._write_csv(cols)
            return
        pa = self._pa
        table = pa.table({n: arrow_array(np.asarray(c)) for n, c in cols.items()})
        if self._writer is None:
            pq = require("pyarrow.parquet", "tables", "--series FILE.parquet")
            self._writer = pq.ParquetWriter(str(self.path), table.schema)
        self._writer.write_table(table)

    def _write_csv(self, cols: dict[str, NDArray[Any]]) -> None:
        if self._text is None:
            self._text = self.path.open("w", encoding="utf-8", newline="")
            head = io.StringIO()
            csv.writer(head, lineterminator="\n").writerow(list(cols))
            self._text.write(head.getvalue())
        rows = zip(*(_cells(np.asarray(c)) for c in cols.values()), strict=True)
        self._text.write("".join(",".join(r) + "\n" for r in rows))

    def close(self) -> None:
        """Finish the file."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._text is not None:
            self._text.close()
            self._text = None

    def move_to(self, target: Path) -> None:
        """Finish the file and move it to ``target`` (an :class:`ecu.io.Outputs` writer)."""
        self.close()
        os.replace(self.path, target)
