"""Streaming replay: a log of any length through the observer in chunks, in bounded memory.

``hil replay`` (:mod:`hil.replay`) holds a whole log: every frame, every stroke record and
the per-stroke series as Python lists, so its memory grows with the log (a 100 000-stroke
bench log takes some 210–300 MB). Here a log is read as a stream of :class:`StrokeChunk`
(16 384 strokes each by default) and the observer runs over one chunk at a time with its
state carried from one chunk to the next:

- **CAN logs** of the project's matrix (:class:`CanLogSource`): python-can's reader is
  iterated frame by frame through the ECU's own :class:`~ecu.supervision.pipeline.ReceivePipeline`
  (its supervisor and assembler keep their state across chunks by construction);
- **stroke logs** (``.parquet``, :class:`StrokeLogSource`): read in record batches;
- **time-based recordings** (``hil import``'s formats, :class:`RecordingSource`): imported
  as they are read (:class:`hil.recording.ImportStream`: chunks of samples resampled onto
  crank events with the state carried across chunks) and replayed chunk by chunk.

The observer (:class:`ObserverStream`) is the open loop of :func:`hil.replay.observe_log`
(same start, the same hold of a missing torque by the model prediction, the same restart
after ``observer.restart_after_strokes`` missing strokes), vectorised: between two such
events its three filters (G̃_nom⁻¹, Q, and the model that bridges a missing torque) run
over the whole run of strokes at once through ``scipy.signal.lfilter``, a run shorter
than :data:`SHORT_RUN` through a Python loop with lfilter's own arithmetic. The states are
those of :class:`~ecu.control.DisturbanceObserver` (which provides the resets), so the
result does not depend on where the chunks are cut: the per-stroke series and every figure
are bit-for-bit the same for any chunk size, including one chunk holding the whole log.
Against the per-stroke path of :func:`hil.replay.observe_log` they agree to rounding
(lfilter adds the terms of the transposed direct form in another order than
:meth:`ecu.lti.LinearFilter.step`): within 1e-9 mg on the test logs.

Sums (the rms figures) are taken over fixed blocks of :data:`SUM_BLOCK` strokes counted
from the start of the log, then added exactly (``math.fsum``), which is what makes them
independent of the chunking, and of a split of the log into stroke ranges observed apart:
:func:`replay_range` gives a range's counts, extremes and block sums (a block a cut runs
through kept as its values), :func:`merge_ranges` the log's figures from them, exactly as
one pass gives them, when every range begins where the whole log's observer restarts
(:func:`restart_points`; ``hil fleet --split-strokes``).
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Final, Protocol

import numpy as np
from numpy.typing import NDArray

from ecu.control import DisturbanceObserver
from ecu.errors import ConfigError
from ecu.lti import LinearFilter
from ecu.report import Report
from ecu.segments import SegmentCounter
from hil.config import HilConfig
from hil.logfiles import ReplayError, check_log_path, library_notes, notes_said

__all__ = [
    "CHUNK_STROKES",
    "CanLogSource",
    "ChunkResult",
    "ObserverPart",
    "ObserverStream",
    "RangeResult",
    "RecordingSource",
    "SeriesWriter",
    "StreamReport",
    "StrokeChunk",
    "StrokeLogArraySource",
    "StrokeLogSource",
    "StrokeSource",
    "merge_ranges",
    "open_source",
    "probe_can_cylinders",
    "replay_range",
    "replay_source",
    "replay_stream",
    "restart_points",
]

Array = NDArray[np.float64]

CHUNK_STROKES: Final[int] = 16_384
"""Strokes per chunk by default: some 3 MB of stroke records and arrays (larger chunks
fragment the heap more than they save in calls: at 65 536 the peak is 30 MB higher)."""

SHORT_RUN: Final[int] = 24
"""Runs shorter than this go through the Python loop (lfilter's call costs more)."""

SUM_BLOCK: Final[int] = 8192
"""Strokes per block of the exact sums."""


# -- the filters, run over arrays ---------------------------------------------------------


class _Iir:
    """A :class:`~ecu.lti.LinearFilter`'s coefficients and state, run over arrays.

    ``run`` gives bit-for-bit what ``scipy.signal.lfilter(b, a, x, zi=state)`` gives, also
    through its Python loop for short inputs (which evaluates lfilter's transposed direct
    form II in lfilter's order: ``y = z₀ + b₀x``, ``zᵢ = zᵢ₊₁ + x·bᵢ₊₁ − y·aᵢ₊₁``).
    """

    __slots__ = ("a", "b", "n", "z")

    def __init__(self, f: LinearFilter) -> None:
        tf = f.tf  # normalised: den[0] == 1
        n = tf.order
        b = np.zeros(n + 1)
        a = np.zeros(n + 1)
        b[: len(tf.num)] = tf.num
        a[: len(tf.den)] = tf.den
        self.b = b
        self.a = a
        self.n = n
        self.z = np.asarray(f.state, dtype=np.float64)

    def run(self, x: Array) -> Array:
        """Filter ``x`` from the current state and advance the state."""
        if self.n == 0:
            return np.asarray(self.b[0] * x, dtype=np.float64)
        if x.size >= SHORT_RUN:
            from scipy import signal

            y, zf = signal.lfilter(self.b, self.a, x, zi=self.z)
            self.z = np.asarray(zf, dtype=np.float64)
            return np.asarray(y, dtype=np.float64)
        return self._loop(x)

    def _loop(self, x: Array) -> Array:
        b = self.b.tolist()
        a = self.a.tolist()
        z = self.z.tolist()
        n = self.n
        out = []
        for xv in x.tolist():
            yv = z[0] + b[0] * xv
            for i in range(n - 1):
                z[i] = z[i + 1] + xv * b[i + 1] - yv * a[i + 1]
            z[n - 1] = xv * b[n] - yv * a[n]
            out.append(yv)
        self.z = np.asarray(z, dtype=np.float64)
        return np.asarray(out, dtype=np.float64)


class _BlockSum:
    """Σx over fixed blocks of :data:`SUM_BLOCK` strokes counted from the log's first stroke
    (each block summed by ``np.sum`` over its values in stroke order), the blocks then added
    exactly (``math.fsum``): the same total however the strokes arrive in chunks, and when
    the log is observed in stroke ranges apart and merged (:meth:`merged`: a block cut by a
    range boundary is summed from its pieces put back together).

    Parameters
    ----------
    start : int
        First stroke of the range observed (0: the whole log).
    """

    __slots__ = ("count", "parts", "start", "sums")

    def __init__(self, start: int = 0) -> None:
        self.sums: list[float] = []  # blocks complete
        self.parts: dict[int, list[Array]] = {}  # blocks begun before `start`, or still open
        self.count = 0
        self.start = start

    def add(self, x: Array, pos: NDArray[np.int64]) -> None:
        """Add the values ``x`` of the strokes ``pos`` (increasing, from the log's start)."""
        if x.size == 0:
            return
        self.count += int(x.size)
        blk = pos // SUM_BLOCK
        cuts = np.flatnonzero(np.diff(blk)) + 1
        for vals, b in zip(
            np.split(x, cuts), blk[np.concatenate([[0], cuts])].tolist(), strict=True
        ):
            self.parts.setdefault(int(b), []).append(np.array(vals, dtype=np.float64))
        last = int(blk[-1])
        for b in [b for b in self.parts if b < last and b * SUM_BLOCK >= self.start]:
            self.sums.append(float(np.sum(np.concatenate(self.parts.pop(b)))))

    @classmethod
    def merged(cls, pieces: Sequence[_BlockSum]) -> _BlockSum:
        """The sums of consecutive stroke ranges, in order, as one."""
        out = cls()
        for p in pieces:
            out.sums.extend(p.sums)
            out.count += p.count
            for b, vals in p.parts.items():
                out.parts.setdefault(b, []).extend(vals)
        return out

    def total(self) -> float:
        return math.fsum(
            [*self.sums, *(float(np.sum(np.concatenate(v))) for v in self.parts.values())]
        )

    def rms(self) -> float | None:
        """sqrt(mean) of the values added (the caller adds squares); None without any."""
        return math.sqrt(self.total() / self.count) if self.count else None


# -- chunks of strokes --------------------------------------------------------------------


@dataclass
class StrokeChunk:
    """Consecutive strokes of a log (NaN where a frame or value is missing).

    Attributes
    ----------
    k : ndarray of int64
        Stroke index.
    t_s : ndarray
        Time of the crank event, s from the log's first stroke with a time.
    torque, air, rpm : ndarray
        N·m, mg per stroke, rev/min.
    valid : ndarray of bool
        Torque and air present and finite.
    segment : ndarray of int64
        Run of consecutive valid strokes, numbered over the whole log; −1 when invalid.
    extra : dict of str to ndarray
        Channels carried through (stroke logs).
    """

    k: NDArray[np.int64]
    t_s: Array
    torque: Array
    air: Array
    rpm: Array
    valid: NDArray[np.bool_]
    segment: NDArray[np.int64]
    extra: dict[str, Array] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.k.size)


class StrokeSource(Protocol):
    """A log read as chunks of strokes; the counts are complete once iterated."""

    source_format: str
    cylinders: int | None
    frames_rejected: int
    supervision: dict[str, dict[str, int]]
    assembly: dict[str, int]

    def chunks(self) -> Iterator[StrokeChunk]: ...


def _check_cylinders(source: StrokeSource, cfgs: Sequence[HilConfig]) -> None:
    """The log's engine must have the nominal model's cylinder count (else a ConfigError)."""
    for cfg in cfgs:
        if source.cylinders is not None and source.cylinders != cfg.nominal.cylinders:
            raise ConfigError(
                f"the log is of a {source.cylinders}-cylinder engine: set nominal.cylinders = "
                f"{source.cylinders} (and a nominal model for it)"
            )


def _one_line(exc: BaseException) -> str:
    return " ".join((str(exc).strip() or type(exc).__name__).split())[:300]


def probe_can_cylinders(path: str | Path, frames: int = 4000) -> int | None:
    """The engine's cylinder count as a CAN log of the project's matrix shows it: the
    highest ``EngineTorque.Cylinder`` among the first ``frames`` frames (the firing order
    visits every cylinder within one cycle); None when none is found or unreadable."""
    import can

    from ecu.bus.codec import FrameCodec
    from ecu.bus.frames import EngineTorque

    codec = FrameCodec()
    top = 0
    try:
        with library_notes("can"), can.LogReader(str(path)) as reader:
            for i, msg in enumerate(reader):
                if i >= frames:
                    break
                if msg.is_error_frame:
                    continue
                v = codec.decode(msg).value
                if isinstance(v, EngineTorque):
                    top = max(top, int(v.cylinder))
    except Exception:  # unreadable: the replay says why
        return None
    return top or None


class CanLogSource:
    """A CAN log of the project's matrix, frame by frame through the ECU's receive pipeline.

    Exactly :func:`hil.replay.strokes_from_log` of :func:`hil.replay.read_log`, in chunks:
    error frames are skipped, the timestamps in ns go to the pipeline, ``t_s`` counts from
    the first stroke with a time, and the counts of the pipeline are complete once the
    chunks have been iterated.

    Parameters
    ----------
    path : path
        A log python-can reads (.blf, .asc, .log, .csv, .trc, …).
    cfg : HilConfig
        ``ecu.*`` (timeouts, counter window, reorder window).
    chunk_strokes : int
        Strokes per chunk.
    """

    source_format = "can"

    def __init__(
        self, path: str | Path, cfg: HilConfig, chunk_strokes: int = CHUNK_STROKES
    ) -> None:
        self.path = Path(path)
        self.cfg = cfg
        self.chunk_strokes = max(1, int(chunk_strokes))
        self.cylinders: int | None = None
        self.frames = 0
        self.frames_rejected = 0
        self.supervision: dict[str, dict[str, int]] = {}
        self.assembly: dict[str, int] = {}

    def chunks(self) -> Iterator[StrokeChunk]:
        """The strokes, chunk by chunk. Raises ReplayError with one line."""
        import can

        from ecu.bus.codec import FrameCodec
        from ecu.supervision.assembler import StrokeRecord
        from ecu.supervision.pipeline import ReceivePipeline

        p = check_log_path(self.path)
        pipeline = ReceivePipeline(self.cfg.ecu, FrameCodec(), requests=False)
        segments = SegmentCounter()
        t0: list[float] = []
        records: list[StrokeRecord] = []
        top_cylinder = 0
        self.frames = 0

        def emit(recs: Sequence[StrokeRecord]) -> StrokeChunk:
            nonlocal top_cylinder
            nan = math.nan
            torque = np.array([nan if r.torque is None else r.torque for r in recs])
            air = np.array([nan if r.air is None else r.air for r in recs])
            t_abs = np.array([nan if r.t_ns is None else r.t_ns / 1e9 for r in recs])
            cyl = [r.cylinder for r in recs if r.cylinder is not None]
            if cyl:
                top_cylinder = max(top_cylinder, max(cyl))
            if not t0:
                fin = np.flatnonzero(np.isfinite(t_abs))
                if fin.size:
                    t0.append(float(t_abs[fin[0]]))
            valid = np.isfinite(torque) & np.isfinite(air)
            return StrokeChunk(
                k=np.array([r.k for r in recs], dtype=np.int64),
                t_s=t_abs - (t0[0] if t0 else 0.0),
                torque=torque,
                air=air,
                rpm=np.array([nan if r.rpm is None else r.rpm for r in recs]),
                valid=valid,
                segment=segments(valid),
            )

        strokes = 0
        with library_notes("can") as said:  # python-can's complaints: said once, below
            try:
                reader = can.LogReader(str(p))
            except ImportError as exc:  # e.g. .mf4 without asammdf
                raise ReplayError(f"log {str(p)!r}: {exc}") from None
            except Exception as exc:
                raise ReplayError(
                    f"log {str(p)!r} is not a readable {p.suffix} file: {_one_line(exc)}"
                ) from None
            with reader:
                frames = iter(reader)
                while True:
                    try:
                        msg = next(frames)
                    except StopIteration:
                        break
                    except Exception as exc:  # a damaged file: the readers raise many kinds
                        raise ReplayError(
                            f"log {str(p)!r} is not a readable {p.suffix} file: {_one_line(exc)}"
                        ) from None
                    if msg.is_error_frame:
                        continue
                    self.frames += 1
                    t = msg.timestamp
                    got = pipeline.push(msg, round(t * 1e9) if math.isfinite(t) else 0).records
                    if got:
                        records += got
                        if len(records) >= self.chunk_strokes:
                            head = records[: self.chunk_strokes]
                            records = records[self.chunk_strokes :]
                            strokes += len(head)
                            yield emit(head)
        if self.frames == 0:
            raise ReplayError(f"log {str(p)!r} holds no frames{notes_said(said, 'python-can')}")
        if said:
            warnings.warn(
                f"python-can skipped what it could not read of {p.name}{notes_said(said, 'first')}",
                stacklevel=2,
            )
        records += pipeline.drain()
        self.frames_rejected = pipeline.rejected
        self.supervision = pipeline.supervisor.stats()
        self.assembly = pipeline.assembler.stats.as_dict()
        while records:
            head = records[: self.chunk_strokes]
            records = records[self.chunk_strokes :]
            strokes += len(head)
            yield emit(head)
        if strokes == 0:
            raise ReplayError("the log holds no EngineTorque/EngineAir frames")
        self.cylinders = top_cylinder or None


class StrokeLogSource:
    """A stroke log of ``hil import`` (Parquet), read in record batches.

    As :func:`hil.replay.strokes_from_strokelog` of :func:`hil.recording.read_strokelog`:
    invalid strokes become NaN torque and air, the optional quantities and extra channels
    are carried through.

    Parameters
    ----------
    path : path
        The ``.parquet`` stroke log.
    chunk_strokes : int
        Strokes per chunk.
    start, stop : int, optional
        Read only the strokes ``start`` … ``stop − 1`` (a range of :func:`replay_range`).
    """

    source_format = "strokelog"

    def __init__(
        self,
        path: str | Path,
        chunk_strokes: int = CHUNK_STROKES,
        start: int = 0,
        stop: int | None = None,
    ) -> None:
        from ecu.identify.strokelog import StrokeLogFile
        from hil.recording import RecordingError
        from hil.recording.strokelog import carried_columns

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
        self.source_format = "strokelog"
        self.recorded_format = str(header.get("source_format", ""))

    def chunks(self) -> Iterator[StrokeChunk]:
        """The strokes, batch by batch."""
        from hil.recording.mapping import CORE_COLUMNS

        columns = [*CORE_COLUMNS, *self._carried]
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
        from hil.recording import ImportStream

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
        from hil.recording import ImportStream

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
            whole = _joined(held)
            full = count - count % size
            for a in range(0, full, size):
                yield _taken(whole, slice(a, a + size))
            held = [_taken(whole, slice(full, count))] if full < count else []
            count -= full
        if count:
            yield _joined(held)


def _joined(parts: Sequence[StrokeChunk]) -> StrokeChunk:
    """Consecutive chunks as one."""
    if len(parts) == 1:
        return parts[0]
    cols = {
        f.name: np.concatenate([getattr(p, f.name) for p in parts])
        for f in fields(StrokeChunk)
        if f.name != "extra"
    }
    extra = {n: np.concatenate([p.extra[n] for p in parts]) for n in parts[0].extra}
    return StrokeChunk(**cols, extra=extra)


def _taken(c: StrokeChunk, s: slice) -> StrokeChunk:
    """The strokes ``s`` of a chunk (views)."""
    cols = {f.name: getattr(c, f.name)[s] for f in fields(StrokeChunk) if f.name != "extra"}
    return StrokeChunk(**cols, extra={n: v[s] for n, v in c.extra.items()})


# -- the observer over chunks ------------------------------------------------------------


@dataclass
class ChunkResult:
    """The observer's series for one chunk (NaN before its start), mg per stroke."""

    air_delayed: Array
    disturbance: Array
    equivalent_input: Array


class ObserverStream:
    """:func:`hil.replay.observe_log`, chunk by chunk, with the state carried over.

    Parameters
    ----------
    cfg : HilConfig
        ``nominal.*`` and ``observer.*``.
    start_stroke : int
        Strokes of the log before the first one pushed (a range of :func:`replay_range`:
        the positions of the sums' blocks and of the largest |d̂| count from the log's
        start).
    """

    def __init__(self, cfg: HilConfig, start_stroke: int = 0) -> None:
        self.obs = DisturbanceObserver(cfg.nominal.dem(), cfg.observer.q())
        self.restart_after = cfg.observer.restart_after_strokes
        self.d = cfg.nominal.d
        self.inv = _Iir(self.obs.inverse)
        self.q = _Iir(self.obs.q)
        self.model = _Iir(self.obs.model)
        self.delay: Array = np.zeros(self.d)
        self.estimate = 0.0
        self.started = False
        self.last_u = math.nan
        self.missing = 0
        self.restarts = 0
        self.strokes = start_stroke  # strokes of the log before the next one pushed
        self.missing_torque = 0
        self.missing_air = 0
        self._d2 = _BlockSum(start_stroke)
        self._e2 = _BlockSum(start_stroke)
        self.max_abs = -math.inf
        self.max_at = -1  # position in the log (0-based stroke count)

    def _reset(self, air: float, torque: float) -> None:
        obs = self.obs
        obs.reset(air, torque)
        self.inv.z = obs.inverse.state
        self.q.z = obs.q.state
        self.model.z = obs.model.state
        self.delay = np.asarray(obs.applied.state, dtype=np.float64)
        self.estimate = obs.estimate

    def push(self, torque: Array, air: Array) -> ChunkResult:
        """Observe a chunk: torque y (N·m) and applied air u (mg), NaN where missing.

        Returns
        -------
        ChunkResult
            u[k−d], d̂[k] and G̃_nom⁻¹·y[k] of every stroke of the chunk.
        """
        y = np.asarray(torque, dtype=np.float64)
        u = np.asarray(air, dtype=np.float64)
        m = int(y.size)
        offset = self.strokes
        self.strokes += m
        out_ud = np.full(m, math.nan)
        out_est = np.full(m, math.nan)
        out_v = np.full(m, math.nan)
        has_y = np.isfinite(y)
        has_u = np.isfinite(u)
        self.missing_torque += m - int(np.count_nonzero(has_y))
        self.missing_air += m - int(np.count_nonzero(has_u))
        s0 = 0
        if not self.started:
            both = np.flatnonzero(has_y & has_u)
            if both.size == 0:
                return ChunkResult(out_ud, out_est, out_v)
            s0 = int(both[0])
            self._reset(float(u[s0]), float(y[s0]))
            self.last_u = float(u[s0])
            self.missing = 0
            self.started = True
        n = m - s0
        if n <= 0:
            return ChunkResult(out_ud, out_est, out_v)
        yy = y[s0:]
        uu = u[s0:]
        hy = has_y[s0:]
        # the air applied: the last finite value (observe_log's last_u)
        pos = np.where(has_u[s0:], np.arange(n), -1)
        np.maximum.accumulate(pos, out=pos)
        ua = np.where(pos >= 0, uu[np.maximum(pos, 0)], self.last_u)
        # runs of present / missing torque; a present torque after restart_after or more
        # missing strokes restarts the observer
        valid_at = np.flatnonzero(hy)
        prev = np.concatenate([[-1 - self.missing], valid_at[:-1]])
        restart = set(valid_at[(valid_at - prev - 1) >= self.restart_after].tolist())
        change = np.flatnonzero(hy[1:] != hy[:-1]) + 1
        bounds = [0, *change.tolist(), n]
        ud_all = np.empty(n)
        est_all = np.empty(n)
        v_all = np.empty(n)
        d = self.d
        for a, b in itertools.pairwise(bounds):
            if hy[a] and a in restart:
                self._reset(float(ua[a]), float(yy[a]))
                self.restarts += 1
            hist = np.concatenate([self.delay, ua[a:b]])
            ud = hist[: b - a]
            self.delay = hist[b - a :] if d else self.delay
            if hy[a]:
                v = self.inv.run(yy[a:b])
                est = self.q.run(v - ud)
                before = np.concatenate([[self.estimate], est[:-1]])
                self.model.run(ud + before)
                self.estimate = float(est[-1])
            else:
                predicted = self.model.run(ud + self.estimate)
                v = self.inv.run(predicted)
                est = np.full(b - a, self.estimate)
            ud_all[a:b] = ud
            est_all[a:b] = est
            v_all[a:b] = v
        self.last_u = float(ua[-1])
        self.missing = (n - 1 - int(valid_at[-1])) if valid_at.size else self.missing + n
        out_ud[s0:] = ud_all
        out_est[s0:] = est_all
        out_v[s0:] = v_all
        # the figures
        first = offset + s0
        at = np.flatnonzero(np.isfinite(est_all))
        fin = est_all[at]
        self._d2.add(fin * fin, first + at)
        if fin.size:
            absd = np.abs(est_all)
            i = int(np.nanargmax(absd))
            if absd[i] > self.max_abs:
                self.max_abs = float(absd[i])
                self.max_at = offset + s0 + i
        err = v_all - ud_all
        at = np.flatnonzero(np.isfinite(err))
        err = err[at]
        self._e2.add(err * err, first + at)
        return ChunkResult(out_ud, out_est, out_v)

    @property
    def rms_disturbance_mg(self) -> float | None:
        """rms of d̂ from the first observed stroke on, mg."""
        return self._d2.rms()

    @property
    def max_disturbance_mg(self) -> float | None:
        """max |d̂|, mg."""
        return self.max_abs if self._d2.count else None

    @property
    def rms_equivalent_input_error_mg(self) -> float:
        """rms of G̃_nom⁻¹·y − u[k−d], mg (NaN before any stroke was observed)."""
        r = self._e2.rms()
        return math.nan if r is None else r


# -- a whole log ------------------------------------------------------------------------


@dataclass
class StreamReport(Report):
    """A log through the observer, streamed (the figures of ``hil replay --json`` without the
    per-stroke series, and what a fleet table needs).

    Attributes
    ----------
    source_format : str
        ``can`` (the project's matrix), ``strokelog``, or the format of the recording.
    cylinders : int or None
        As the log states it (None: a CAN log whose frames do not say).
    strokes, segments, strokes_invalid : int
        Strokes, runs of valid strokes, strokes without a valid torque and air.
    frames_rejected : int
        Frames the supervisor refused (CAN logs).
    duration_s : float or None
        Last minus first crank-event time, s.
    rpm_min, rpm_max : float or None
        Speed range over the valid strokes, rev/min.
    rms_disturbance_mg, max_disturbance_mg : float or None
        Of the estimate d̂, mg per stroke.
    max_disturbance_k : int or None
        Stroke index of the largest |d̂|.
    max_disturbance_t_s : float or None
        Its time, s.
    rms_equivalent_input_error_mg : float
        rms of G̃_nom⁻¹·y − u[k−d], mg: how closely the nominal model tracks the engine.
    missing_torque_strokes, missing_air_strokes : int
        Strokes without the one or the other.
    observer_restarts : int
        Restarts after a gap of ``observer.restart_after_strokes``.
    supervision, assembly : dict
        The receive pipeline's counts (CAN logs).
    chunks : int
        Chunks read.
    """

    source_format: str
    cylinders: int | None
    strokes: int
    segments: int
    strokes_invalid: int
    frames_rejected: int
    duration_s: float | None
    rpm_min: float | None
    rpm_max: float | None
    rms_disturbance_mg: float | None
    max_disturbance_mg: float | None
    max_disturbance_k: int | None
    max_disturbance_t_s: float | None
    rms_equivalent_input_error_mg: float
    missing_torque_strokes: int
    missing_air_strokes: int
    observer_restarts: int
    supervision: dict[str, dict[str, int]]
    assembly: dict[str, int]
    chunks: int


SeriesSink = Callable[[StrokeChunk, ChunkResult], None]
"""Receives every chunk with the observer's series (e.g. a Parquet writer)."""


def replay_source(
    source: StrokeSource,
    cfgs: Sequence[HilConfig],
    *,
    sinks: Sequence[SeriesSink | None] = (),
) -> list[StreamReport]:
    """Stream one source through one observer per configuration (a single read of the log).

    Parameters
    ----------
    source : StrokeSource
        The log.
    cfgs : sequence of HilConfig
        One configuration per observer (their ``nominal.*`` and ``observer.*``).
    sinks : sequence of callables, optional
        Per configuration, a receiver of every chunk and its result.

    Returns
    -------
    list of StreamReport
        One per configuration, in order.

    Raises
    ------
    ReplayError
        The log is unreadable, holds no strokes, or no stroke has both values.
    ConfigError
        The log's cylinder count is not ``nominal.cylinders``.
    """
    _check_cylinders(source, cfgs)
    return merge_ranges([replay_range(source, cfgs, sinks=sinks)], source)


@dataclass
class ObserverPart:
    """One observer's figures over a stroke range (see :class:`RangeResult`)."""

    d2: _BlockSum
    e2: _BlockSum
    max_abs: float
    max_k: int | None
    max_t: float | None
    missing_torque: int
    missing_air: int
    restarts: int
    started: bool
    started_at_first: bool


@dataclass
class RangeResult:
    """What a range of a log's strokes gives through the observers (a Dask task's result):
    counts, extremes and the block sums of :class:`_BlockSum`, merged exactly into the log's
    figures by :func:`merge_ranges`.

    A range must begin where the observer of the whole log restarts (a torque after at
    least ``observer.restart_after_strokes`` strokes without one, the air there too: see
    :func:`restart_points`): there its state is a function of that stroke alone, so the
    range observed from it alone gives the same numbers.
    """

    start: int
    strokes: int
    invalid: int
    chunks: int
    seg_top: int
    t_first: float
    t_last: float
    rpm_lo: float
    rpm_hi: float
    observers: list[ObserverPart]


def replay_range(
    source: StrokeSource,
    cfgs: Sequence[HilConfig],
    *,
    sinks: Sequence[SeriesSink | None] = (),
    start_stroke: int = 0,
) -> RangeResult:
    """The strokes of ``source`` (the whole log, or a range of it from stroke
    ``start_stroke``) through one observer per configuration.

    Raises
    ------
    ReplayError
        The log is unreadable.
    ConfigError
        The log's cylinder count is not ``nominal.cylinders``.
    """
    _check_cylinders(source, cfgs)
    observers = [ObserverStream(cfg, start_stroke) for cfg in cfgs]
    sink_list = list(sinks) + [None] * (len(cfgs) - len(sinks))
    max_k: list[int | None] = [None] * len(cfgs)
    max_t: list[float | None] = [None] * len(cfgs)
    first_stroke: list[bool] = [False] * len(cfgs)
    strokes = invalid = chunks = 0
    seg_top = -1
    t_first = t_last = math.nan
    rpm_lo, rpm_hi = math.inf, -math.inf
    for chunk in source.chunks():
        start = start_stroke + strokes
        chunks += 1
        strokes += len(chunk)
        invalid += int(chunk.valid.size - np.count_nonzero(chunk.valid))
        if chunk.segment.size:
            seg_top = max(seg_top, int(chunk.segment.max()))
        fin_t = chunk.t_s[np.isfinite(chunk.t_s)]
        if fin_t.size:
            if math.isnan(t_first):
                t_first = float(fin_t[0])
            t_last = float(fin_t[-1])
        r = chunk.rpm[chunk.valid]
        r = r[np.isfinite(r)]
        if r.size:
            rpm_lo = min(rpm_lo, float(r.min()))
            rpm_hi = max(rpm_hi, float(r.max()))
        for i, (obs, sink) in enumerate(zip(observers, sink_list, strict=True)):
            before = obs.max_at
            was = obs.started
            res = obs.push(chunk.torque, chunk.air)
            if not was and obs.started and start == start_stroke:
                first_stroke[i] = math.isfinite(float(res.disturbance[0]))
            if sink is not None:
                sink(chunk, res)
            if obs.max_at != before:  # the largest |d̂| so far lies in this chunk
                j = obs.max_at - start
                max_k[i] = int(chunk.k[j])
                t = float(chunk.t_s[j])
                max_t[i] = t if math.isfinite(t) else None
    return RangeResult(
        start=start_stroke,
        strokes=strokes,
        invalid=invalid,
        chunks=chunks,
        seg_top=seg_top,
        t_first=t_first,
        t_last=t_last,
        rpm_lo=rpm_lo,
        rpm_hi=rpm_hi,
        observers=[
            ObserverPart(
                d2=obs._d2,
                e2=obs._e2,
                max_abs=obs.max_abs,
                max_k=max_k[i],
                max_t=max_t[i],
                missing_torque=obs.missing_torque,
                missing_air=obs.missing_air,
                restarts=obs.restarts,
                started=obs.started,
                started_at_first=first_stroke[i],
            )
            for i, obs in enumerate(observers)
        ],
    )


def merge_ranges(parts: Sequence[RangeResult], source: Any) -> list[StreamReport]:
    """The figures of a log from those of its consecutive stroke ranges (in order), exactly
    as one pass over the whole log gives them.

    Parameters
    ----------
    parts : sequence of RangeResult
        The ranges, in order, together the whole log.
    source : StrokeSource-like
        ``source_format``, ``cylinders``, ``frames_rejected``, ``supervision``, ``assembly``.

    Raises
    ------
    ReplayError
        No strokes, or no stroke with both a torque and an air value.
    """
    strokes = sum(p.strokes for p in parts)
    if strokes == 0:
        raise ReplayError("the log holds no strokes")
    firsts = [p.t_first for p in parts if math.isfinite(p.t_first)]
    lasts = [p.t_last for p in parts if math.isfinite(p.t_last)]
    rpm_lo = min(p.rpm_lo for p in parts)
    rpm_hi = max(p.rpm_hi for p in parts)
    reports = []
    for i in range(len(parts[0].observers)):
        obs = [p.observers[i] for p in parts]
        if not any(o.started for o in obs):
            raise ReplayError("no stroke of the log has both a torque and an air value")
        # a range that starts the observer at its first stroke is a restart of the whole
        # log's observer when one before it had started
        restarts = sum(o.restarts for o in obs)
        restarts += sum(
            1
            for j, o in enumerate(obs)
            if j and o.started_at_first and any(x.started for x in obs[:j])
        )
        best: ObserverPart | None = None
        for o in obs:
            if o.d2.count and (best is None or o.max_abs > best.max_abs):
                best = o
        d2 = _BlockSum.merged([o.d2 for o in obs])
        e2 = _BlockSum.merged([o.e2 for o in obs])
        e_rms = e2.rms()
        reports.append(
            StreamReport(
                source_format=source.source_format,
                cylinders=source.cylinders,
                strokes=strokes,
                segments=max(p.seg_top for p in parts) + 1,
                strokes_invalid=sum(p.invalid for p in parts),
                frames_rejected=source.frames_rejected,
                duration_s=(lasts[-1] - firsts[0]) if firsts else None,
                rpm_min=rpm_lo if math.isfinite(rpm_lo) else None,
                rpm_max=rpm_hi if math.isfinite(rpm_hi) else None,
                rms_disturbance_mg=d2.rms(),
                max_disturbance_mg=best.max_abs if best is not None else None,
                max_disturbance_k=best.max_k if best is not None else None,
                max_disturbance_t_s=best.max_t if best is not None else None,
                rms_equivalent_input_error_mg=math.nan if e_rms is None else e_rms,
                missing_torque_strokes=sum(o.missing_torque for o in obs),
                missing_air_strokes=sum(o.missing_air for o in obs),
                observer_restarts=restarts,
                supervision=source.supervision,
                assembly=source.assembly,
                chunks=sum(p.chunks for p in parts),
            )
        )
    return reports


def restart_points(
    path: str | Path, restart_after: int, every: int, batch_strokes: int = 1 << 16
) -> list[int]:
    """Where a stroke log can be cut into ranges observed apart: strokes with a valid torque
    and air after at least ``restart_after`` strokes without a torque (the observer of the
    whole log restarts there), the first at least ``every`` strokes from the log's start,
    each next at least ``every`` after the one before. One pass over three columns.
    """
    from ecu.identify.strokelog import StrokeLogFile
    from hil.recording import RecordingError

    f = StrokeLogFile(path, error=RecordingError)
    cuts: list[int] = []
    gap = 0  # strokes without a torque just before the batch
    pos = 0
    for b in f.batches(["valid", "torque_nm", "air_mg"], batch_strokes):
        valid = b["valid"]
        has_y = valid & np.isfinite(b["torque_nm"])
        has_u = valid & np.isfinite(b["air_mg"])
        n = int(valid.size)
        at_y = np.flatnonzero(has_y)
        prev = np.concatenate([[-1 - gap], at_y[:-1]])
        ok = at_y[((at_y - prev - 1) >= restart_after) & has_u[at_y]]
        for k in (ok + pos).tolist():
            if k >= (cuts[-1] if cuts else 0) + every:
                cuts.append(int(k))
        gap = (n - 1 - int(at_y[-1])) if at_y.size else gap + n
        pos += n
    return cuts


class SeriesWriter:
    """``hil replay --series`` streamed: one Parquet row group per chunk, the columns of
    :func:`hil.replay.series_columns` (``k``, ``t_s``, ``segment``, ``valid``, ``rpm``,
    ``air_mg``, ``torque_nm``, ``equivalent_input_mg``, ``disturbance_mg``, the extras).

    Use as a sink of :func:`replay_source` and :meth:`close` it; the file is written to
    ``path`` as it comes (the caller stages it, e.g. with :class:`ecu.io.Outputs`).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._writer: Any = None

    def __call__(self, chunk: StrokeChunk, res: ChunkResult) -> None:
        from ecu.identify.strokelog import arrow_array, load_pyarrow

        load_pyarrow()
        import pyarrow as pa
        import pyarrow.parquet as pq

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
        }
        for name, c in chunk.extra.items():
            cols.setdefault(name, c)
        table = pa.table({n: arrow_array(c) for n, c in cols.items()})
        if self._writer is None:
            self._writer = pq.ParquetWriter(str(self.path), table.schema)
        self._writer.write_table(table)

    def close(self) -> None:
        """Finish the file."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def open_source(
    path: str | Path,
    cfg: HilConfig,
    *,
    mapping: Any = None,
    dbc: str | Path | None = None,
    chunk_strokes: int = CHUNK_STROKES,
) -> StrokeSource:
    """The streaming source of a log, by its kind.

    ``.parquet``: a stroke log; a CAN log without a ``mapping`` naming a DBC: the project's
    matrix through the receive pipeline (its cylinder count probed from the first frames);
    anything else: a time-based recording imported with ``mapping``.

    Raises
    ------
    ReplayError, RecordingError, ConfigError
        One line: unreadable, unknown format, a recording without a mapping.
    """
    from hil.recording import detect_format

    p = Path(path)
    if p.suffix.lower() == ".parquet":
        return StrokeLogSource(p, chunk_strokes)
    fmt = detect_format(p, None if mapping is None else mapping.format)
    user_dbc = dbc is not None or (mapping is not None and mapping.can.dbc is not None)
    if fmt == "can" and not (user_dbc and mapping is not None):
        src = CanLogSource(p, cfg, chunk_strokes)
        src.cylinders = probe_can_cylinders(p)
        return src
    if mapping is None:
        if fmt != "me7logger":
            raise ConfigError(
                f"{str(p)!r} is a {fmt} file: give --mapping FILE.toml naming its channels "
                "(docs/how-to/own-logs.md)"
            )
        from hil.recording import load_mapping

        mapping = load_mapping("me7logger")
    return RecordingSource(p, mapping, dbc, chunk_strokes)


def replay_stream(
    path: str | Path,
    cfg: HilConfig,
    *,
    mapping: Any = None,
    dbc: str | Path | None = None,
    chunk_strokes: int = CHUNK_STROKES,
    series: str | Path | None = None,
) -> StreamReport:
    """``hil replay LOG`` through the observer, streamed: bounded memory for any length.

    Parameters
    ----------
    path : path
        A CAN log of the project's matrix, a stroke log (``.parquet``) or a time-based
        recording (with ``mapping``; an ME7Logger CSV takes the ``me7logger`` preset).
    cfg : HilConfig
        The configuration (``nominal``, ``observer``, ``ecu``).
    mapping : ImportMapping, optional
        For a time-based recording (or a CAN log in a user's matrix, with its DBC).
    dbc : path, optional
        DBC of a CAN log in a user's matrix.
    chunk_strokes : int
        Strokes per chunk.
    series : path, optional
        Write the per-stroke series there (Parquet).

    Returns
    -------
    StreamReport
        The figures of the log.
    """
    source = open_source(path, cfg, mapping=mapping, dbc=dbc, chunk_strokes=chunk_strokes)
    if series is None:
        return replay_source(source, [cfg])[0]
    writer = SeriesWriter(series)
    try:
        return replay_source(source, [cfg], sinks=[writer])[0]
    finally:
        writer.close()
