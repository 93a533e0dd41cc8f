"""The stroke log: one row per crank event, and the summary of an import.

Columns (docs/reference/mapping.md; ``hil replay --series`` without the observer's): ``k``,
``t_s``, ``segment``, ``valid``, ``rpm``, ``air_mg``, ``torque_nm``, the optional ``throttle``,
``pedal``, ``gear``, ``spark`` and every extra channel under its log name. A Parquet file
carries the cylinder count, the source format and the units in its schema metadata (key
``ecu-dob.strokelog``) and is written atomically (a temporary file beside the target, then
``os.replace``: :func:`ecu.io.write_with`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
from numpy.typing import NDArray

from ecu.identify.strokelog import METADATA_KEY, StrokeLogFile, arrow_array, load_pyarrow
from ecu.io import write_with
from hil.recording.mapping import CORE_COLUMNS, OPTIONAL_QUANTITIES
from hil.recording.readers import RecordingError

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "METADATA_KEY",
    "ROW_GROUP_STROKES",
    "ImportSummary",
    "StrokeLog",
    "StrokeLogWriter",
    "StrokeRate",
    "carried_columns",
    "read_strokelog",
]

FloatArray = NDArray[np.float64]


@dataclass
class StrokeLog:
    """A recording on crank events: one entry per stroke (segment k−1 → k).

    Attributes
    ----------
    k : ndarray of int64
        Stroke index, 0 … n−1, counted through gaps (strokes the engine made while the
        logger was silent are counted, invalid).
    t_s : ndarray of float64
        Time of the crank event that ends stroke k, s.
    segment : ndarray of int64
        Run of consecutive valid strokes the stroke belongs to, 0, 1, …; −1 when invalid.
    valid : ndarray of bool
        False for strokes in a dropout, with the engine stopped (below ``stop_rpm``),
        touching a non-finite speed, air or torque sample or one outside its plausible
        range, or with an air outside ``mapping.air.range_mg``; their values are NaN.
    rpm : ndarray of float64
        Engine speed, rev/min.
    air_mg : ndarray of float64
        Air per stroke (per cylinder charge), mg.
    torque_nm : ndarray of float64
        Torque, N·m.
    cylinders : int
        Cylinders of the engine.
    source_format : str
        ``me7logger``, ``csv``, ``mdf`` or ``can``.
    strokes_per_cycle : int
        4 (four-stroke) or 2.
    throttle, pedal, gear, spark : ndarray of float64, optional
        The optional quantities, in the mapping's units (``units``).
    extra : dict of str to ndarray of float64
        Extra channels by log name, in their own units.
    units : dict of str to str
        Unit of every column that has one.
    """

    k: NDArray[np.int64]
    t_s: FloatArray
    segment: NDArray[np.int64]
    valid: NDArray[np.bool_]
    rpm: FloatArray
    air_mg: FloatArray
    torque_nm: FloatArray
    cylinders: int
    source_format: str
    strokes_per_cycle: int = 4
    throttle: FloatArray | None = None
    pedal: FloatArray | None = None
    gear: FloatArray | None = None
    spark: FloatArray | None = None
    extra: dict[str, FloatArray] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.k.size)

    @property
    def strokes_invalid(self) -> int:
        """Strokes marked invalid."""
        return int(self.k.size - np.count_nonzero(self.valid))

    @property
    def segments(self) -> int:
        """Runs of consecutive valid strokes."""
        return int(self.segment.max()) + 1 if self.segment.size and self.segment.max() >= 0 else 0

    def optional(self) -> dict[str, FloatArray]:
        """The optional quantities present, by column name."""
        out: dict[str, FloatArray] = {}
        for name in OPTIONAL_QUANTITIES:
            v = getattr(self, name)
            if v is not None:
                out[name] = v
        return out

    def columns(self) -> dict[str, NDArray[Any]]:
        """Every column in order: the core ones, the optional quantities, the extras."""
        cols: dict[str, NDArray[Any]] = {
            "k": self.k,
            "t_s": self.t_s,
            "segment": self.segment,
            "valid": self.valid,
            "rpm": self.rpm,
            "air_mg": self.air_mg,
            "torque_nm": self.torque_nm,
        }
        cols.update(self.optional())
        cols.update(self.extra)
        return cols

    def to_dataframe(self) -> pd.DataFrame:
        """The log as a pandas DataFrame (one row per stroke; ``attrs`` carry the header)."""
        import pandas as pd

        df = pd.DataFrame(self.columns())
        df.attrs.update(self._header())
        return df

    def _header(self) -> dict[str, Any]:
        return {
            "version": 1,
            "cylinders": self.cylinders,
            "strokes_per_cycle": self.strokes_per_cycle,
            "source_format": self.source_format,
            "units": dict(self.units),
            "optional": list(self.optional()),
            "extra": list(self.extra),
        }

    def write_parquet(self, path: str | Path) -> None:
        """Write the log as Parquet, atomically (temporary file beside ``path``, then
        ``os.replace``), in row groups of :data:`ROW_GROUP_STROKES` (:class:`StrokeLogWriter`:
        the same file as a log written piece by piece)."""

        def write(tmp: Path) -> None:
            w = StrokeLogWriter(tmp)
            w.write(self)
            w.close()

        write_with(path, write)


ROW_GROUP_STROKES: Final[int] = 16_384
"""Strokes per Parquet row group of a stroke log (some 1 MB of the core columns; the
writer needs some 4 MB per row group)."""


class StrokeLogWriter:
    """A stroke log written as its pieces come (a streamed import), in row groups of
    :data:`ROW_GROUP_STROKES`: the file is the same byte for byte however the strokes are
    cut into pieces (:meth:`StrokeLog.write_parquet` is this with one piece). It holds at
    most one row group and one piece.

    Parameters
    ----------
    path : path
        Written directly (the caller stages it: :func:`ecu.io.stage`, :class:`ecu.io.Outputs`).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.strokes = 0
        self._writer: Any = None
        self._schema: Any = None
        self._parts: list[Any] = []
        self._held = 0

    def write(self, log: StrokeLog) -> None:
        """Append the strokes of ``log`` (every piece with the same columns and header)."""
        load_pyarrow()
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({name: arrow_array(col) for name, col in log.columns().items()})
        if self._schema is None:
            meta = dict(table.schema.metadata or {})
            meta[METADATA_KEY] = json.dumps(log._header()).encode("utf-8")
            self._schema = table.schema.with_metadata(meta)
            # no dictionary pages: the signals are floats with few repeats, and building
            # the dictionaries takes 30 MB per row group instead of 14
            self._writer = pq.ParquetWriter(str(self.path), self._schema, use_dictionary=False)
        table = table.replace_schema_metadata(self._schema.metadata)
        if not table.schema.equals(self._schema, check_metadata=True):
            raise RecordingError("a piece of the stroke log has other columns than the first")
        self.strokes += table.num_rows
        self._parts.append(table)
        self._held += table.num_rows
        self._flush(final=False)

    def _flush(self, *, final: bool) -> None:
        import pyarrow as pa

        if not self._parts or (self._held < ROW_GROUP_STROKES and not final):
            return
        table = pa.concat_tables(self._parts) if len(self._parts) > 1 else self._parts[0]
        n = table.num_rows
        full = n - n % ROW_GROUP_STROKES
        upto = n if final else full
        if upto:
            self._writer.write_table(table.slice(0, upto), row_group_size=ROW_GROUP_STROKES)
        rest = table.slice(upto)
        self._parts = [rest] if rest.num_rows else []
        self._held = rest.num_rows

    def close(self, empty: StrokeLog | None = None) -> None:
        """Finish the file; ``empty`` gives the columns and header of a log without strokes
        when nothing was written."""
        if self._writer is None:
            if empty is None:
                raise RecordingError("a stroke log without columns")
            self.write(empty)
        self._flush(final=True)
        self._writer.close()


def read_strokelog(path: str | Path, *, cylinders: int | None = None) -> StrokeLog:
    """Read a stroke log written by :meth:`StrokeLog.write_parquet` (through the one reader
    of the format, :class:`ecu.identify.strokelog.StrokeLogFile`).

    Parameters
    ----------
    path : path
        Parquet file.
    cylinders : int, optional
        For a Parquet file with the columns but without this project's metadata.

    Raises
    ------
    RecordingError
        Not a Parquet file, or a column missing.
    """
    f = StrokeLogFile(path, error=RecordingError)
    header = f.header
    n_cyl = header.get("cylinders", cylinders)
    if n_cyl is None:
        raise RecordingError(f"{str(f.path)!r} does not say how many cylinders the engine has")
    optional_names = [n for n in OPTIONAL_QUANTITIES if n in f.names]
    extra_names = [n for n in carried_columns(f) if n not in optional_names]
    cols = f.read([*CORE_COLUMNS, *optional_names, *extra_names])
    return StrokeLog(
        k=cols["k"],
        t_s=cols["t_s"],
        segment=cols["segment"],
        valid=cols["valid"],
        rpm=cols["rpm"],
        air_mg=cols["air_mg"],
        torque_nm=cols["torque_nm"],
        cylinders=int(n_cyl),
        source_format=str(header.get("source_format", "")),
        strokes_per_cycle=int(header.get("strokes_per_cycle", 4)),
        extra={n: cols[n] for n in extra_names},
        units=dict(header.get("units", {})),
        **{n: cols[n] for n in optional_names},
    )


def carried_columns(f: StrokeLogFile) -> list[str]:
    """The optional quantities and the extra channels of a stroke log, in order."""
    known = set(CORE_COLUMNS) | set(OPTIONAL_QUANTITIES)
    extra_names = f.header.get("extra") or [n for n in f.names if n not in known]
    return [n for n in OPTIONAL_QUANTITIES if n in f.names] + [
        n for n in extra_names if n in f.names
    ]


@dataclass(frozen=True)
class StrokeRate:
    """Crank events per second over the valid strokes (NaN when there are none)."""

    median: float
    min: float
    max: float

    def to_json(self) -> dict[str, float | None]:
        """``{"median", "min", "max"}``; NaN becomes null."""
        return {"median": _num(self.median), "min": _num(self.min), "max": _num(self.max)}


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True)
class ImportSummary:
    """What an import gave (the JSON of ``hil import --json``, docs/reference/json.md).

    Attributes
    ----------
    source_format : str
        Format read.
    strokes : int
        Rows of the stroke log (valid and invalid).
    segments : int
        Runs of consecutive valid strokes.
    strokes_invalid : int
        Strokes marked invalid (dropouts, engine stopped, non-finite values, values outside
        the plausible ranges).
    strokes_implausible : int
        Of those, strokes with a speed, air or torque outside its plausible range
        (``mapping.speed.range_rpm`` …; the warnings say which).
    duration_s : float
        Span of the recording, s.
    sample_rate_hz : float
        Nominal sample rate of the recording (its median time step), Hz.
    stroke_rate_hz : StrokeRate
        Crank events per second over the valid strokes.
    rpm_min, rpm_max : float
        Speed range over the valid strokes, rev/min.
    cylinders : int
        Cylinders.
    warnings : list of str
        What the user must know (sampling far below the stroke rate, dropouts …).
    units : dict of str to str
        Unit of each stroke log column.
    """

    source_format: str
    strokes: int
    segments: int
    strokes_invalid: int
    strokes_implausible: int
    duration_s: float
    sample_rate_hz: float
    stroke_rate_hz: StrokeRate
    rpm_min: float
    rpm_max: float
    cylinders: int
    warnings: list[str]
    units: dict[str, str]

    def to_json(self) -> dict[str, Any]:
        """The summary with the design's keys (and ``units``); NaN becomes null."""
        return {
            "source_format": self.source_format,
            "strokes": self.strokes,
            "segments": self.segments,
            "strokes_invalid": self.strokes_invalid,
            "strokes_implausible": self.strokes_implausible,
            "duration_s": _num(self.duration_s),
            "sample_rate_hz": _num(self.sample_rate_hz),
            "stroke_rate_hz": self.stroke_rate_hz.to_json(),
            "rpm_min": _num(self.rpm_min),
            "rpm_max": _num(self.rpm_max),
            "cylinders": self.cylinders,
            "warnings": list(self.warnings),
            "units": dict(self.units),
        }
