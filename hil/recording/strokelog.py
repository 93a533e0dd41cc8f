"""The stroke log: one row per crank event, and the summary of an import.

Columns (DESIGN §5, ``hil replay --series`` without the observer's): ``k``, ``t_s``,
``segment``, ``valid``, ``rpm``, ``air_mg``, ``torque_nm``, the optional ``throttle``,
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

from ecu.io import write_with
from hil.recording.mapping import CORE_COLUMNS, OPTIONAL_QUANTITIES
from hil.recording.readers import RecordingError

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["ImportSummary", "StrokeLog", "StrokeRate", "read_strokelog"]

METADATA_KEY: Final[bytes] = b"ecu-dob.strokelog"
"""Parquet schema metadata key of the stroke log's JSON header."""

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
        False for strokes in a dropout, with the engine stopped (below ``stop_rpm``) or
        touching a non-finite speed, air or torque sample; their values are NaN.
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
        ``os.replace``)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        arrays = {name: pa.array(col) for name, col in self.columns().items()}
        table = pa.table(arrays)
        meta = dict(table.schema.metadata or {})
        meta[METADATA_KEY] = json.dumps(self._header()).encode("utf-8")
        table = table.replace_schema_metadata(meta)

        def write(tmp: Path) -> None:
            pq.write_table(table, str(tmp))

        write_with(path, write)


def read_strokelog(path: str | Path, *, cylinders: int | None = None) -> StrokeLog:
    """Read a stroke log written by :meth:`StrokeLog.write_parquet`.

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
    import pyarrow.parquet as pq

    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"stroke log {str(p)!r} does not exist")
    try:
        table = pq.read_table(str(p))
    except Exception as exc:
        msg = " ".join(str(exc).split())[:200]
        raise RecordingError(f"{str(p)!r} is not a Parquet stroke log: {msg}") from None
    raw = (table.schema.metadata or {}).get(METADATA_KEY)
    header: dict[str, Any] = json.loads(raw.decode("utf-8")) if raw else {}
    names = list(table.column_names)
    missing = [c for c in CORE_COLUMNS if c not in names]
    if missing:
        raise RecordingError(f"{str(p)!r} is not a stroke log: no column {missing[0]!r}")
    n_cyl = header.get("cylinders", cylinders)
    if n_cyl is None:
        raise RecordingError(f"{str(p)!r} does not say how many cylinders the engine has")

    def col(name: str, dtype: Any) -> NDArray[Any]:
        return np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=dtype)

    optional = {n: col(n, np.float64) for n in OPTIONAL_QUANTITIES if n in names}
    known = set(CORE_COLUMNS) | set(OPTIONAL_QUANTITIES)
    extra_names = header.get("extra") or [n for n in names if n not in known]
    return StrokeLog(
        k=col("k", np.int64),
        t_s=col("t_s", np.float64),
        segment=col("segment", np.int64),
        valid=col("valid", np.bool_),
        rpm=col("rpm", np.float64),
        air_mg=col("air_mg", np.float64),
        torque_nm=col("torque_nm", np.float64),
        cylinders=int(n_cyl),
        source_format=str(header.get("source_format", "")),
        strokes_per_cycle=int(header.get("strokes_per_cycle", 4)),
        extra={n: col(n, np.float64) for n in extra_names if n in names},
        units=dict(header.get("units", {})),
        **optional,
    )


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
    """What an import gave (the JSON of ``hil import --json``, DESIGN §5).

    Attributes
    ----------
    source_format : str
        Format read.
    strokes : int
        Rows of the stroke log (valid and invalid).
    segments : int
        Runs of consecutive valid strokes.
    strokes_invalid : int
        Strokes marked invalid (dropouts, engine stopped, non-finite values).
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
            "duration_s": _num(self.duration_s),
            "sample_rate_hz": _num(self.sample_rate_hz),
            "stroke_rate_hz": self.stroke_rate_hz.to_json(),
            "rpm_min": _num(self.rpm_min),
            "rpm_max": _num(self.rpm_max),
            "cylinders": self.cylinders,
            "warnings": list(self.warnings),
            "units": dict(self.units),
        }
