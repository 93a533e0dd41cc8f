"""Read a stroke log (DESIGN §5) for identification, without the ``hil`` package.

A stroke log is the Parquet file that ``hil import --out X.parquet`` writes: one row per
crank event with the columns ``k``, ``t_s``, ``segment``, ``valid``, ``rpm``, ``air_mg``,
``torque_nm`` and any extra channels, and a JSON header in the schema metadata under the key
``ecu-dob.strokelog`` (``cylinders``, ``source_format``, ``units``, ``extra``). The layers
rule that ``ecu`` never imports ``hil``, so this module reads that format itself with
pyarrow; it is the same format, and a test reads the same file with both readers.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from ecu.errors import EcuDobError
from ecu.model import MAX_CYLINDERS
from ecu.segments import segments_of

__all__ = ["METADATA_KEY", "IdentifyError", "StrokeData", "read_stroke_log"]

METADATA_KEY: Final[bytes] = b"ecu-dob.strokelog"
"""Parquet schema metadata key of the stroke log's JSON header (DESIGN §5)."""

COLUMNS: Final[tuple[str, ...]] = ("k", "t_s", "segment", "valid", "rpm", "air_mg", "torque_nm")
"""The core columns of a stroke log."""

FloatArray = NDArray[np.float64]


class IdentifyError(EcuDobError):
    """A log that cannot be identified from: unreadable, too short, not excited."""


@dataclass(frozen=True)
class StrokeData:
    """One stroke log as arrays, the input of :func:`ecu.identify.identify`.

    Attributes
    ----------
    name : str
        Where it came from (for messages and the JSON).
    segment : ndarray of int64
        Run of consecutive valid strokes each stroke belongs to (−1: invalid).
    valid : ndarray of bool
        False where the log has no usable value (dropout, stopped engine).
    rpm : ndarray of float64
        Engine speed, rev/min.
    air_mg : ndarray of float64
        Throttle (or MAF) air per stroke, mg.
    torque_nm : ndarray of float64
        Torque per stroke, N·m (or the channel chosen with ``torque_channel``, scaled).
    cylinders : int
        Cylinders of the engine, 1…12.
    source_format : str
        What the log was imported from (``can``, ``me7logger``, …; empty if unknown).
    torque_source : str
        The column the torque was taken from.
    t_s : ndarray of float64
        Time of each crank event, s.
    extra : dict of str to ndarray
        The other numeric channels of the log.
    torque_resolution : float
        Step of the torque's quantisation, N·m (a CAN signal's resolution; 0: none known).
    """

    name: str
    segment: NDArray[np.int64]
    valid: NDArray[np.bool_]
    rpm: FloatArray
    air_mg: FloatArray
    torque_nm: FloatArray
    cylinders: int
    source_format: str = ""
    torque_source: str = "torque_nm"
    t_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    extra: dict[str, FloatArray] = field(default_factory=dict)
    torque_resolution: float = 0.0

    def __len__(self) -> int:
        return int(self.air_mg.size)

    @classmethod
    def from_arrays(
        cls,
        air_mg: Any,
        torque_nm: Any,
        *,
        cylinders: int = 4,
        rpm: Any = 1500.0,
        valid: Any = None,
        name: str = "arrays",
        torque_resolution: float = 0.0,
    ) -> StrokeData:
        """A log from plain arrays (tests, scripts): segments follow from ``valid``.

        Parameters
        ----------
        air_mg, torque_nm : array_like
            Per-stroke air (mg) and torque (N·m).
        cylinders : int
            Cylinders of the engine.
        rpm : float or array_like
            Engine speed, rev/min.
        valid : array_like of bool, optional
            Usable strokes (default: the finite ones).
        torque_resolution : float
            Quantisation step of the torque, N·m (0: none).
        """
        u = np.asarray(air_mg, dtype=float)
        y = np.asarray(torque_nm, dtype=float)
        r = np.broadcast_to(np.asarray(rpm, dtype=float), u.shape).copy()
        ok = np.isfinite(u) & np.isfinite(y) & np.isfinite(r)
        if valid is not None:
            ok &= np.asarray(valid, dtype=bool)
        return cls(
            name=name,
            segment=segments_of(ok),
            valid=ok,
            rpm=r,
            air_mg=u,
            torque_nm=y,
            cylinders=cylinders,
            t_s=np.arange(u.size, dtype=float),
            torque_resolution=torque_resolution,
        )


def read_stroke_log(
    path: str | Path,
    *,
    torque_channel: str | None = None,
    torque_scale: float = 1.0,
    cylinders: int | None = None,
    torque_resolution: float | None = None,
) -> StrokeData:
    """Read a Parquet stroke log (DESIGN §5) into :class:`StrokeData`.

    Parameters
    ----------
    path : path
        The ``.parquet`` file ``hil import`` wrote.
    torque_channel : str, optional
        Take the torque from this column instead of ``torque_nm`` (e.g. ME7's basic torque
        ``mibas_w``), multiplied by ``torque_scale`` (e.g. 6 N·m per % for MDNORM 600 N·m).
    cylinders : int, optional
        For a file with the columns but without this project's metadata.
    torque_resolution : float, optional
        Quantisation step of the torque, N·m. By default the resolution of
        ``EngineTorque.IndicatedTorque`` in ``dbc/engine.dbc`` for a log imported from our
        CAN frames (``source_format = "can"``), else 0.

    Raises
    ------
    IdentifyError
        Not a Parquet stroke log, a column missing, or the cylinder count unknown (one line).
    """
    import pyarrow.parquet as pq

    p = Path(path)
    if not p.is_file():
        raise IdentifyError(f"stroke log {str(p)!r} does not exist")
    if not math.isfinite(torque_scale) or torque_scale == 0.0:
        raise IdentifyError(f"--torque-scale must be finite and non-zero, got {torque_scale!r}")
    try:
        table = pq.read_table(str(p))
    except Exception as exc:
        msg = " ".join(str(exc).split())[:160]
        raise IdentifyError(
            f"{str(p)!r} is not a Parquet stroke log ({msg}); make one with hil import"
        ) from None
    raw = (table.schema.metadata or {}).get(METADATA_KEY)
    try:
        header: dict[str, Any] = json.loads(raw.decode("utf-8")) if raw else {}
    except (ValueError, UnicodeDecodeError):
        raise IdentifyError(f"{str(p)!r}: the stroke log header is not valid JSON") from None
    names = list(table.column_names)
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise IdentifyError(f"{str(p)!r} is not a stroke log: no column {missing[0]!r}")
    n_cyl = header.get("cylinders", cylinders)
    if not isinstance(n_cyl, int) or not 1 <= n_cyl <= MAX_CYLINDERS:
        raise IdentifyError(
            f"{str(p)!r} does not say how many cylinders the engine has (1…{MAX_CYLINDERS})"
        )

    def col(name: str, dtype: Any) -> NDArray[Any]:
        try:
            return np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=dtype)
        except (TypeError, ValueError):
            raise IdentifyError(f"{str(p)!r}: column {name!r} is not numeric") from None

    source = "torque_nm"
    torque = col("torque_nm", np.float64)
    if torque_channel is not None:
        if torque_channel not in names:
            have = ", ".join(n for n in names if n not in COLUMNS) or "none"
            raise IdentifyError(
                f"{str(p)!r} has no channel {torque_channel!r} (extra channels: {have})"
            )
        torque = col(torque_channel, np.float64) * torque_scale
        source = torque_channel if torque_scale == 1.0 else f"{torque_channel}×{torque_scale:g}"
    valid = col("valid", np.bool_)
    air = col("air_mg", np.float64)
    rpm = col("rpm", np.float64)
    valid = valid & np.isfinite(air) & np.isfinite(torque) & np.isfinite(rpm)
    segment = col("segment", np.int64)
    # A torque channel of our choosing may be missing where the log's own torque is not:
    # split the log's segments there too, so that no state is carried across a gap.
    segment = np.where(valid, segment, -1)
    breaks = np.concatenate([[True], (segment[1:] != segment[:-1]) | ~valid[:-1]])
    renumbered = np.where(valid, np.cumsum(breaks & valid) - 1, -1).astype(np.int64)
    extra = {
        n: col(n, np.float64)
        for n in names
        if n not in COLUMNS and n != torque_channel and _numeric(table.schema.field(n).type)
    }
    fmt = str(header.get("source_format", ""))
    if torque_resolution is None:
        torque_resolution = 0.0
        if fmt == "can" and torque_channel is None:
            torque_resolution = dbc_torque_resolution()
    return StrokeData(
        name=p.name,
        segment=renumbered,
        valid=valid,
        rpm=rpm,
        air_mg=air,
        torque_nm=torque,
        cylinders=int(n_cyl),
        source_format=fmt,
        torque_source=source,
        t_s=col("t_s", np.float64),
        extra=extra,
        torque_resolution=float(torque_resolution),
    )


def dbc_torque_resolution() -> float:
    """Resolution of ``EngineTorque``'s torque signal in ``dbc/engine.dbc``, N·m."""
    from ecu.bus.codec import FrameCodec
    from ecu.bus.frames import EngineTorque, signal

    return float(FrameCodec().resolution(EngineTorque.NAME, signal(EngineTorque, "torque_nm")))


def _numeric(arrow_type: Any) -> bool:
    import pyarrow as pa

    return bool(
        pa.types.is_floating(arrow_type)
        or pa.types.is_integer(arrow_type)
        or pa.types.is_boolean(arrow_type)
    )
