"""Stroke logs and time-based recordings read as chunks of strokes (CAN logs:
:mod:`hil.stream.canlog`)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ecu.strokelog import COLUMNS, StrokeLogFile, carried_columns
from hil.recording import ImportStream, RecordingError
from hil.stream.chunks import CHUNK_STROKES, StrokeChunk, joined, taken


class StrokeLogSource:
    """A stroke log of ``hil import`` (Parquet), read in record batches.

    Invalid strokes become NaN torque and air; the optional quantities and extra channels
    are carried through.

    Parameters
    ----------
    path : path
        The ``.parquet`` stroke log.
    chunk_strokes : int
        Strokes per chunk.
    start, stop : int, optional
        Read only the strokes ``start`` … ``stop − 1`` (a range of
        :func:`hil.stream.replay_range`).
    """

    source_format = "strokelog"

    def __init__(
        self,
        path: str | Path,
        chunk_strokes: int = CHUNK_STROKES,
        start: int = 0,
        stop: int | None = None,
    ) -> None:
        self.path = Path(path)
        self.chunk_strokes = max(1, int(chunk_strokes))
        self.start, self.stop = int(start), stop
        self.frames_rejected = 0
        self.supervision: dict[str, dict[str, int]] = {}
        self.assembly: dict[str, int] = {}
        self._file = StrokeLogFile(self.path, error=RecordingError)
        self.rows = self._file.rows
        header = self._file.header
        n_cyl = header.get("cylinders")
        if n_cyl is None:
            raise RecordingError(
                f"{str(self.path)!r} does not say how many cylinders the engine has"
            )
        self.cylinders: int | None = int(n_cyl)
        self._carried = carried_columns(self._file)
        self.recorded_format = str(header.get("source_format", ""))

    def chunks(self) -> Iterator[StrokeChunk]:
        """The strokes, batch by batch."""
        columns = [*COLUMNS, *self._carried]
        for b in self._file.batches(columns, self.chunk_strokes, self.start, self.stop):
            valid = b["valid"]
            yield StrokeChunk(
                k=b["k"],
                t_s=b["t_s"],
                torque=np.where(valid, b["torque_nm"], math.nan),
                air=np.where(valid, b["air_mg"], math.nan),
                rpm=b["rpm"],
                valid=valid,
                segment=b["segment"],
                extra={n: b[n] for n in self._carried},
            )


class StrokeLogArraySource:
    """A :class:`~hil.recording.StrokeLog` already in memory, served in chunks."""

    def __init__(
        self, log: Any, chunk_strokes: int = CHUNK_STROKES, source_format: str | None = None
    ) -> None:
        self.log = log
        self.chunk_strokes = max(1, int(chunk_strokes))
        self.cylinders: int | None = int(log.cylinders)
        self.source_format = source_format or str(log.source_format)
        self.frames_rejected = 0
        self.supervision: dict[str, dict[str, int]] = {}
        self.assembly: dict[str, int] = {}

    def chunks(self) -> Iterator[StrokeChunk]:
        """The strokes in chunks (views of the log's arrays)."""
        log = self.log
        carried = {**log.optional(), **log.extra}
        n = len(log)
        for a in range(0, n, self.chunk_strokes):
            s = slice(a, min(n, a + self.chunk_strokes))
            valid = np.asarray(log.valid[s], dtype=bool)
            yield StrokeChunk(
                k=np.asarray(log.k[s], dtype=np.int64),
                t_s=np.asarray(log.t_s[s], dtype=np.float64),
                torque=np.where(valid, log.torque_nm[s], math.nan),
                air=np.where(valid, log.air_mg[s], math.nan),
                rpm=np.asarray(log.rpm[s], dtype=np.float64),
                valid=valid,
                segment=np.asarray(log.segment[s], dtype=np.int64),
                extra={name: np.asarray(v[s], dtype=np.float64) for name, v in carried.items()},
            )


class RecordingSource:
    """A time-based recording (``hil import``'s formats), imported as it is read: chunks of
    samples are resampled onto crank events as they come (:class:`hil.recording.ImportStream`)
    and the strokes served in chunks, so that memory stays bounded whatever the length.

    Parameters
    ----------
    path : path
        ME7Logger CSV, any CSV, MDF, or a CAN log with a user DBC.
    mapping : ImportMapping
        Channels, units, engine (:func:`hil.recording.load_mapping`).
    dbc : path, optional
        DBC of a CAN log.
    chunk_strokes : int
        Strokes per chunk (at most).
    """

    def __init__(
        self,
        path: str | Path,
        mapping: Any,
        dbc: str | Path | None = None,
        chunk_strokes: int = CHUNK_STROKES,
    ) -> None:
        self.path = Path(path)
        self.mapping = mapping
        self.dbc = dbc
        self.chunk_strokes = max(1, int(chunk_strokes))
        self.cylinders: int | None = int(mapping.engine.cylinders)
        self.frames_rejected = 0
        self.supervision: dict[str, dict[str, int]] = {}
        self.assembly: dict[str, int] = {}
        self._import = ImportStream(path, mapping, dbc)  # checks the file and the mapping now
        self.source_format = self._import.recording.table.source_format

    def chunks(self) -> Iterator[StrokeChunk]:
        """The strokes, chunk by chunk (the recording is read again on every call)."""
        imp = (
            self._import
            if not self._import.done
            else ImportStream(self.path, self.mapping, self.dbc)
        )
        self._import = imp
        # a piece is the strokes of one chunk of samples, of any length: the chunks served
        # are of chunk_strokes (the last aside), what is left of a piece held for the next
        size = self.chunk_strokes
        held: list[StrokeChunk] = []
        count = 0
        for piece in imp.logs():
            held.extend(StrokeLogArraySource(piece, len(piece)).chunks())
            count += len(piece)
            if count < size:
                continue
            whole = joined(held)
            full = count - count % size
            for a in range(0, full, size):
                yield taken(whole, slice(a, a + size))
            held = [taken(whole, slice(full, count))] if full < count else []
            count -= full
        if count:
            yield joined(held)
