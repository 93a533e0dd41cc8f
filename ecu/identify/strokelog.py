"""Read a stroke log (docs/reference/mapping.md) for identification, without ``hil``.

A stroke log is the Parquet file that ``hil import --out X.parquet`` writes: one row per
crank event with the columns ``k``, ``t_s``, ``segment``, ``valid``, ``rpm``, ``air_mg``,
``torque_nm`` and any extra channels, and a JSON header in the schema metadata under the key
``ecu-dob.strokelog`` (``cylinders``, ``source_format``, ``units``, ``extra``). The layers
rule that ``ecu`` never imports ``hil``, so the one reader of the format lives here
(:class:`StrokeLogFile`: the header, the columns whole or in record batches) and
``hil.recording.read_strokelog`` and ``hil.stream.StrokeLogSource`` use it.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ecu.errors import EcuDobError
from ecu.model import MAX_CYLINDERS
from ecu.segments import segments_of

__all__ = [
    "COLUMNS",
    "MAX_STROKES",
    "METADATA_KEY",
    "PLAUSIBLE",
    "IdentifyError",
    "PhysicalRanges",
    "StrokeData",
    "StrokeLogFile",
    "arrow_array",
    "load_pyarrow",
    "numpy_array",
    "read_stroke_log",
    "spread_segments",
]

METADATA_KEY: Final[bytes] = b"ecu-dob.strokelog"
"""Parquet schema metadata key of the stroke log's JSON header (docs/reference/mapping.md)."""

COLUMNS: Final[tuple[str, ...]] = ("k", "t_s", "segment", "valid", "rpm", "air_mg", "torque_nm")
"""The core columns of a stroke log."""

FloatArray = NDArray[np.float64]


class PhysicalRanges(NamedTuple):
    """What a stroke's quantities can physically be (low, high): outside, a value is a
    corrupt sample, not a measurement. The import mapping's default ranges, and the strokes
    ``ecu identify`` takes as valid."""

    rpm: tuple[float, float] = (0.0, 20_000.0)
    air_mg: tuple[float, float] = (0.0, 5_000.0)
    torque_nm: tuple[float, float] = (-1_000.0, 5_000.0)
    air_flow_g_per_s: tuple[float, float] = (-50.0, 2_000.0)  # a hot film reads backflow


PLAUSIBLE: Final[PhysicalRanges] = PhysicalRanges()
"""The default ranges."""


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
    note : str
        What the reader left out (``max_strokes``), for the report's warnings ("" if nothing).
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
    note: str = ""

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


BATCH_STROKES: Final[int] = 65_536
"""Strokes per record batch of :class:`StrokeLogFile` (some 3 MB of the core columns)."""

DTYPES: Final[dict[str, Any]] = {"k": np.int64, "segment": np.int64, "valid": np.bool_}
"""The dtypes of the integer and boolean core columns (every other column is float64)."""

Columns = dict[str, NDArray[Any]]
"""Columns of a stroke log by name."""


class StrokeLogFile:
    """An open Parquet stroke log (docs/reference/mapping.md): its header and columns, read
    whole or in record batches (the one reader of the format; ``hil`` uses it too).

    Parameters
    ----------
    path : path
        The ``.parquet`` file.
    error : type of EcuDobError
        Raised with one line for a missing or unreadable file, a header that is not JSON,
        or a core column missing (``hil`` passes its ``RecordingError``).

    Attributes
    ----------
    header : dict
        The JSON header (``cylinders``, ``source_format``, ``units``, ``extra`` …; empty for
        a Parquet file with the columns but without this project's metadata).
    names : list of str
        The columns, in order.
    rows : int
        Strokes in the file.
    """

    def __init__(self, path: str | Path, *, error: type[EcuDobError] = IdentifyError) -> None:
        load_pyarrow()
        import pyarrow.parquet as pq

        self.path = Path(path)
        self.error = error
        p = self.path
        if not p.is_file():
            raise error(f"stroke log {str(p)!r} does not exist")
        try:
            # no pre-buffering: it reads ahead whole row groups of every column asked for
            self._file = pq.ParquetFile(str(p), pre_buffer=False, buffer_size=1 << 20)
            schema = self._file.schema_arrow
        except Exception as exc:
            raise error(
                f"{str(p)!r} is not a Parquet stroke log ({_one_line(exc)[:160]}); "
                "make one with hil import"
            ) from None
        raw = (schema.metadata or {}).get(METADATA_KEY)
        try:
            header = json.loads(raw.decode("utf-8")) if raw else {}
        except (ValueError, UnicodeDecodeError):
            raise error(f"{str(p)!r}: the stroke log header is not valid JSON") from None
        self.header: dict[str, Any] = header if isinstance(header, dict) else {}
        self.schema = schema
        self.names: list[str] = list(schema.names)
        self.rows = int(self._file.metadata.num_rows)
        missing = [c for c in COLUMNS if c not in self.names]
        if missing:
            raise error(f"{str(p)!r} is not a stroke log: no column {missing[0]!r}")

    def numeric(self, name: str) -> bool:
        """Column ``name`` holds numbers (or booleans)."""
        return _numeric(self.schema.field(name).type)

    def _arrays(self, batch: Any, columns: Sequence[str], dtypes: dict[str, Any]) -> Columns:
        out: Columns = {}
        for name in columns:
            c = batch.column(batch.schema.get_field_index(name))
            try:
                out[name] = numpy_array(c, dtypes.get(name, np.float64))
            except (TypeError, ValueError) as exc:
                raise self.error(f"{str(self.path)!r}: column {name!r} {exc}") from None
        return out

    def batches(
        self,
        columns: Sequence[str],
        batch_size: int = BATCH_STROKES,
        start: int = 0,
        stop: int | None = None,
    ) -> Iterator[Columns]:
        """The ``columns`` as numpy arrays, ``batch_size`` strokes at a time (``k`` and
        ``segment`` int64, ``valid`` bool, the others float64); the strokes ``start`` to
        ``stop`` only (reading only the row groups that hold them)."""
        cols = list(dict.fromkeys(columns))
        end = self.rows if stop is None else min(int(stop), self.rows)
        meta = self._file.metadata
        sizes = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
        edges = np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)]).astype(np.int64)
        groups = [i for i in range(len(sizes)) if edges[i] < end and edges[i + 1] > start]
        try:
            if not groups:
                return
            # one thread: decoding the columns of a stroke log's row groups in parallel is
            # no faster here, and it holds twice the memory (per thread arenas, buffers)
            it = self._file.iter_batches(
                batch_size=max(1, int(batch_size)),
                columns=cols,
                row_groups=groups,
                use_threads=False,
            )
            pos = int(edges[groups[0]])
            for batch in it:
                n = batch.num_rows
                a, b = max(start - pos, 0), min(end - pos, n)
                pos += n
                if b <= a:
                    continue
                if a > 0 or b < n:
                    batch = batch.slice(a, b - a)
                yield self._arrays(batch, cols, DTYPES)
        except EcuDobError:
            raise
        except Exception as exc:
            raise self.error(
                f"{str(self.path)!r}: cannot read the stroke log: {_one_line(exc)}"
            ) from None

    def read(self, columns: Sequence[str]) -> Columns:
        """The ``columns`` of the whole file (see :meth:`batches`)."""
        parts: dict[str, list[NDArray[Any]]] = {c: [] for c in dict.fromkeys(columns)}
        for b in self.batches(columns):
            for c, v in b.items():
                parts[c].append(v)
        return {
            c: np.concatenate(v) if v else np.zeros(0, dtype=DTYPES.get(c, np.float64))
            for c, v in parts.items()
        }


def load_pyarrow() -> None:
    """Import pyarrow and ``pyarrow.parquet`` for stroke logs (call it before ``import
    pyarrow`` in a function that reads or writes one).

    When this is the first import of pyarrow in the process, Arrow is set to allocate with
    the C library's ``malloc`` (``ARROW_DEFAULT_MEMORY_POOL=system``; a value already in
    the environment is kept, and the variable stays for the processes started later).
    Arrow's default allocator, mimalloc, keeps the pages that the Parquet writer's page and
    compression buffers (of many sizes) went through: writing a million strokes of twelve
    columns took 27 MB with it against 8 MB with ``malloc``, and 11 against 5 for 25 000
    strokes. Limit: once pyarrow is loaded (pandas loads it), its allocator stays.
    """
    if "pyarrow" not in sys.modules:
        os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")
    import pyarrow.parquet  # noqa: F401


# pyarrow's own numpy conversions (``pa.array(ndarray)``, ``Array.to_numpy``, even zero-copy)
# import pandas when it is installed: 45 MB of resident memory in a process that needs none
# of it (a streamed import, replay or identification). The two below go through the Arrow
# buffers instead: the same arrays, value for value, for the types a stroke log holds.


def arrow_array(values: NDArray[Any]) -> Any:
    """A 1-D numpy array of numbers or booleans as a ``pyarrow.Array`` (no nulls; NaN stays
    a value), without pyarrow's numpy converter: what ``pyarrow.array(values)`` gives.

    Raises
    ------
    TypeError
        Not a 1-D array of booleans, integers or floats.
    """
    load_pyarrow()
    import pyarrow as pa

    x = np.ascontiguousarray(values)
    if x.ndim != 1 or x.dtype.kind not in "biuf":
        raise TypeError(f"not a 1-D numeric array ({x.dtype}, {x.ndim}-D)")
    if not x.dtype.isnative:  # (a big-endian array: Arrow's buffers are native)
        x = x.astype(x.dtype.newbyteorder("="))
    if x.dtype.kind == "b":
        bits = np.packbits(x, bitorder="little")  # Arrow's validity-style bit order
        return pa.Array.from_buffers(pa.bool_(), x.size, [None, pa.py_buffer(bits)])
    return pa.Array.from_buffers(pa.from_numpy_dtype(x.dtype), x.size, [None, pa.py_buffer(x)])


def numpy_array(column: Any, dtype: Any = np.float64) -> NDArray[Any]:
    """A ``pyarrow.Array`` of numbers or booleans as a numpy array of ``dtype`` (a copy),
    without pyarrow's numpy converter: what ``np.asarray(column.to_numpy(False), dtype)``
    gives. Missing values (a foreign file's; ours have none) become NaN in a float array
    and False in a boolean one.

    Raises
    ------
    TypeError
        Not a numeric or boolean column.
    ValueError
        Missing values in a column read as integers.
    """
    import pyarrow as pa

    t = column.type
    n, off = len(column), column.offset
    bufs = column.buffers()
    if pa.types.is_boolean(t):
        raw = (
            np.frombuffer(bufs[1], dtype=np.uint8) if bufs[1] is not None else np.zeros(0, np.uint8)
        )
        values = np.unpackbits(raw, count=off + n, bitorder="little")[off:].astype(np.bool_)
    elif pa.types.is_integer(t) or pa.types.is_floating(t):
        np_type = np.dtype(t.to_pandas_dtype())  # a type mapping only: pandas is not imported
        values = np.frombuffer(bufs[1], dtype=np_type, count=n, offset=off * np_type.itemsize)
    else:
        raise TypeError(f"is not numeric ({t})")
    out = np.array(values, dtype=dtype)
    if column.null_count:
        bits = np.frombuffer(bufs[0], dtype=np.uint8)
        missing = ~np.unpackbits(bits, count=off + n, bitorder="little")[off:].astype(np.bool_)
        if out.dtype.kind == "f":
            out[missing] = np.nan
        elif out.dtype.kind == "b":
            out[missing] = False
        else:
            raise ValueError("has missing values")
    return out


def _one_line(exc: BaseException) -> str:
    return " ".join((str(exc).strip() or type(exc).__name__).split())[:300]


class _Renumber:
    """Segments split where the chosen torque is missing too, renumbered 0, 1, … over the
    whole log, one batch at a time (the same numbers as over the whole log at once)."""

    def __init__(self) -> None:
        self.prev_segment = -1
        self.prev_valid = False
        self.count = 0

    def __call__(self, segment: NDArray[np.int64], valid: NDArray[np.bool_]) -> NDArray[np.int64]:
        seg = np.where(valid, segment, -1)
        if seg.size == 0:
            return seg.astype(np.int64)
        prev_seg = np.concatenate([[self.prev_segment], seg[:-1]])
        prev_ok = np.concatenate([[self.prev_valid], valid[:-1]])
        breaks = (seg != prev_seg) | ~prev_ok
        starts = breaks & valid
        out = np.where(valid, np.cumsum(starts) - 1 + self.count, -1).astype(np.int64)
        self.count += int(np.count_nonzero(starts))
        self.prev_segment = int(seg[-1])
        self.prev_valid = bool(valid[-1])
        return out


MAX_STROKES: Final[int] = 500_000
"""Most valid strokes an identification holds by default (``--max-strokes``): some 20 MB
of log and 40 MB of residuals, Jacobian and series in the fit."""


def spread_segments(lengths: NDArray[np.int64], budget: int) -> NDArray[np.int64]:
    """How many strokes to take from the start of each segment: all of them when they fit
    in ``budget``, else whole segments spread evenly over the log (segment i is taken when
    the strokes taken before it are fewer than the budget's share of the strokes up to
    its end), the one that reaches the budget cut to it.

    Parameters
    ----------
    lengths : ndarray of int64
        Strokes of each segment, in log order.
    budget : int
        Most strokes in all.
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    if int(lengths.sum()) <= budget:
        return lengths.copy()
    clipped = np.minimum(lengths, budget)
    share = budget / float(clipped.sum())
    take = np.zeros_like(clipped)
    kept = 0
    for i, (n, c) in enumerate(zip(clipped.tolist(), np.cumsum(clipped).tolist(), strict=True)):
        if kept < share * c and kept < budget:
            take[i] = min(n, budget - kept)
            kept += int(take[i])
    return take


class _Position:
    """Position of every valid stroke in its segment, counted across batches."""

    def __init__(self) -> None:
        self.seg = -1
        self.count = 0

    def __call__(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        m = ids.size
        if m == 0:
            return np.zeros(0, dtype=np.int64)
        ar = np.arange(m, dtype=np.int64)
        starts = np.concatenate([[True], ids[1:] != ids[:-1]])
        pos = ar - np.maximum.accumulate(np.where(starts, ar, 0))
        if int(ids[0]) == self.seg:
            pos[ids == self.seg] += self.count
        self.seg = int(ids[-1])
        self.count = int(pos[-1]) + 1
        return pos


def read_stroke_log(
    path: str | Path,
    *,
    torque_channel: str | None = None,
    torque_scale: float = 1.0,
    cylinders: int | None = None,
    torque_resolution: float | None = None,
    batch_strokes: int = BATCH_STROKES,
    max_strokes: int | None = None,
    extra: bool = True,
) -> StrokeData:
    """Read a Parquet stroke log (docs/reference/mapping.md) into :class:`StrokeData`.

    The file is read in record batches of ``batch_strokes``: what is held is the arrays of
    :class:`StrokeData` (air, torque, speed, time: 8 bytes each per stroke, segment 8,
    validity 1, and the extra channels), never the Parquet table besides them. With
    ``max_strokes`` and a log of more valid strokes, it is read twice: first the segments'
    lengths, then only the strokes of the segments :func:`spread_segments` keeps (the
    arrays then hold those strokes only, and ``note`` says what was left out): memory
    bounded whatever the log's length.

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
    batch_strokes : int
        Strokes per record batch read.
    max_strokes : int, optional
        Most valid strokes kept (None: all).
    extra : bool
        Read the extra channels too (the fit does not use them).

    A stroke with a speed, air or torque outside :data:`PLAUSIBLE` (a corrupt sample, a
    torque scale of 1e300) is taken as invalid, and said in ``note``.

    Raises
    ------
    IdentifyError
        Not a Parquet stroke log, a column missing, the cylinder count unknown, or no valid
        stroke with physical values (one line).
    """
    p = Path(path)
    if not p.is_file():
        raise IdentifyError(f"stroke log {str(p)!r} does not exist")
    if not math.isfinite(torque_scale) or torque_scale == 0.0:
        raise IdentifyError(f"--torque-scale must be finite and non-zero, got {torque_scale!r}")
    f = StrokeLogFile(p)
    header, names = f.header, f.names
    n_cyl = header.get("cylinders", cylinders)
    if not isinstance(n_cyl, int) or not 1 <= n_cyl <= MAX_CYLINDERS:
        raise IdentifyError(
            f"{str(p)!r} does not say how many cylinders the engine has (1…{MAX_CYLINDERS})"
        )
    source = "torque_nm"
    if torque_channel is not None:
        if torque_channel not in names:
            have = ", ".join(n for n in names if n not in COLUMNS) or "none"
            raise IdentifyError(
                f"{str(p)!r} has no channel {torque_channel!r} (extra channels: {have})"
            )
        source = torque_channel if torque_scale == 1.0 else f"{torque_channel}×{torque_scale:g}"
    extra_names = [
        n for n in names if extra and n not in COLUMNS and n != torque_channel and f.numeric(n)
    ]
    wanted = ["t_s", "segment", "valid", "rpm", "air_mg", "torque_nm", *extra_names]
    if torque_channel is not None:
        wanted.append(torque_channel)
    parts: dict[str, list[NDArray[Any]]] = {
        n: [] for n in ("segment", "valid", "rpm", "air_mg", "torque", "t_s", *extra_names)
    }

    outside = [0, 0]  # valid strokes with finite values, and those outside PLAUSIBLE

    def batches(columns: Sequence[str]) -> Iterator[tuple[Columns, FloatArray, Any, Any]]:
        renumber = _Renumber()
        outside[:] = [0, 0]
        for b in f.batches(columns, batch_strokes):
            torque = b["torque_nm"]
            if torque_channel is not None:
                torque = b[torque_channel] * torque_scale
            valid = b["valid"] & np.isfinite(b["air_mg"]) & np.isfinite(torque)
            valid &= np.isfinite(b["rpm"])
            # a value no engine has (a corrupt sample, a scale of 1e300) is no measurement
            ok = np.ones(valid.size, dtype=np.bool_)
            for x, (lo, hi) in zip((b["rpm"], b["air_mg"], torque), PLAUSIBLE[:3], strict=True):
                ok &= (x >= lo) & (x <= hi)
            outside[0] += int(np.count_nonzero(valid))
            outside[1] += int(np.count_nonzero(valid & ~ok))
            valid &= ok
            # A torque channel of our choosing may be missing where the log's own torque is
            # not: split the log's segments there too, so that no state is carried across a
            # gap.
            yield b, torque, valid, renumber(b["segment"], valid)

    take: NDArray[np.int64] | None = None
    note = ""
    if max_strokes is not None:
        lengths = np.zeros(0, dtype=np.int64)  # 8 bytes per segment
        core = ["segment", "valid", "rpm", "air_mg", "torque_nm"]
        for _, _, valid, seg in batches(core + ([torque_channel] if torque_channel else [])):
            ids = seg[valid]
            if ids.size:
                lo = int(ids[0])
                c = np.bincount(ids - lo)
                if lengths.size < lo + c.size:
                    lengths = np.concatenate(
                        [lengths, np.zeros(lo + c.size - lengths.size, np.int64)]
                    )
                lengths[lo : lo + c.size] += c
        if int(lengths.sum()) > max_strokes:
            take = spread_segments(lengths, max_strokes)
            note = (
                f"{int(take.sum())} of its {int(lengths.sum())} valid strokes read "
                f"(max_strokes {max_strokes}): {int(np.count_nonzero(take))} of "
                f"{lengths.size} segments, spread over the log"
            )
    position = _Position()
    for b, torque, valid, seg in batches(wanted):
        sel: Any = slice(None)
        if take is not None:
            at = np.flatnonzero(valid)
            ids = seg[at]
            sel = np.zeros(valid.size, dtype=bool)
            sel[at] = position(ids) < take[ids]
            valid, seg = valid[sel], seg[sel]
        parts["segment"].append(seg)
        parts["valid"].append(valid)
        parts["rpm"].append(b["rpm"][sel])
        parts["air_mg"].append(b["air_mg"][sel])
        parts["torque"].append(torque[sel])
        parts["t_s"].append(b["t_s"][sel])
        for n in extra_names:
            parts[n].append(b[n][sel])

    def cat(name: str, dtype: Any) -> NDArray[Any]:
        v = parts[name]
        return np.concatenate(v) if v else np.zeros(0, dtype=dtype)

    if outside[1]:
        r = PLAUSIBLE
        what = (
            f"a speed, air or torque outside {r.rpm[0]:g}…{r.rpm[1]:g} rpm, {r.air_mg[0]:g}…"
            f"{r.air_mg[1]:g} mg, {r.torque_nm[0]:g}…{r.torque_nm[1]:g} N·m"
        )
        if outside[1] == outside[0]:
            raise IdentifyError(
                f"{str(p)!r}: each of its {outside[0]} valid strokes has {what}: a corrupt log, "
                "or a wrong --torque-scale"
            )
        note = "; ".join([note] * bool(note) + [f"{outside[1]} strokes with {what}: invalid"])
    fmt = str(header.get("source_format", ""))
    if torque_resolution is None:
        torque_resolution = 0.0
        if fmt == "can" and torque_channel is None:
            torque_resolution = dbc_torque_resolution()
    return StrokeData(
        name=p.name,
        segment=cat("segment", np.int64),
        valid=cat("valid", np.bool_),
        rpm=cat("rpm", np.float64),
        air_mg=cat("air_mg", np.float64),
        torque_nm=cat("torque", np.float64),
        cylinders=int(n_cyl),
        source_format=fmt,
        torque_source=source,
        t_s=cat("t_s", np.float64),
        extra={n: cat(n, np.float64) for n in extra_names},
        torque_resolution=float(torque_resolution),
        note=note,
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
