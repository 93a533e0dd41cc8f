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
  by :func:`hil.recording.import_recording` and then replayed in chunks. The import itself
  holds the recording's samples (at the logger's rate, e.g. 7 400 samples for the 370 s
  ME7 log at 20 Hz); it is not chunked yet.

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
independent of the chunking.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Protocol

import numpy as np
from numpy.typing import NDArray

from ecu.control import DisturbanceObserver
from ecu.errors import ConfigError
from ecu.lti import LinearFilter
from ecu.report import Report
from hil.config import HilConfig
from hil.replay import ReplayError, check_log_path

__all__ = [
    "CHUNK_STROKES",
    "CanLogSource",
    "ChunkResult",
    "ObserverStream",
    "RecordingSource",
    "SeriesWriter",
    "StreamReport",
    "StrokeChunk",
    "StrokeLogArraySource",
    "StrokeLogSource",
    "StrokeSource",
    "open_source",
    "probe_can_cylinders",
    "replay_source",
    "replay_stream",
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
    """Σx over fixed blocks of :data:`SUM_BLOCK` values counted from the first one, the blocks
    then added exactly: the same total however the values arrive in pieces."""

    __slots__ = ("blocks", "count", "tail")

    def __init__(self) -> None:
        self.blocks: list[float] = []
        self.tail: Array = np.zeros(0)
        self.count = 0

    def add(self, x: Array) -> None:
        self.count += int(x.size)
        buf = np.concatenate([self.tail, x]) if self.tail.size else x
        full = buf.size // SUM_BLOCK
        for i in range(full):
            self.blocks.append(float(np.sum(buf[i * SUM_BLOCK : (i + 1) * SUM_BLOCK])))
        self.tail = np.array(buf[full * SUM_BLOCK :], dtype=np.float64)

    def total(self) -> float:
        return math.fsum([*self.blocks, float(np.sum(self.tail))])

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


class _Segments:
    """Numbers runs of valid strokes across chunks as :func:`hil.replay._segments` does over
    the whole log."""

    __slots__ = ("count", "prev")

    def __init__(self) -> None:
        self.prev = False
        self.count = 0

    def __call__(self, valid: NDArray[np.bool_]) -> NDArray[np.int64]:
        if valid.size == 0:
            return np.zeros(0, dtype=np.int64)
        before = np.concatenate([[self.prev], valid[:-1]])
        starts = valid & ~before
        seg = np.cumsum(starts) - 1 + self.count
        self.count += int(np.count_nonzero(starts))
        self.prev = bool(valid[-1])
        return np.where(valid, seg, -1).astype(np.int64)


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
        with can.LogReader(str(path)) as reader:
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
        segments = _Segments()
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
            raise ReplayError(f"log {str(p)!r} holds no frames")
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
    """

    source_format = "strokelog"

    def __init__(self, path: str | Path, chunk_strokes: int = CHUNK_STROKES) -> None:
        import json

        import pyarrow.parquet as pq

        from hil.recording import RecordingError
        from hil.recording.mapping import CORE_COLUMNS, OPTIONAL_QUANTITIES
        from hil.recording.strokelog import METADATA_KEY

        self.path = Path(path)
        self.chunk_strokes = max(1, int(chunk_strokes))
        self.frames_rejected = 0
        self.supervision: dict[str, dict[str, int]] = {}
        self.assembly: dict[str, int] = {}
        p = self.path
        if not p.is_file():
            raise RecordingError(f"stroke log {str(p)!r} does not exist")
        try:
            self._file = pq.ParquetFile(str(p))
        except Exception as exc:
            raise RecordingError(
                f"{str(p)!r} is not a Parquet stroke log: {_one_line(exc)[:200]}"
            ) from None
        schema = self._file.schema_arrow
        raw = (schema.metadata or {}).get(METADATA_KEY)
        header: dict[str, Any] = json.loads(raw.decode("utf-8")) if raw else {}
        names = list(schema.names)
        missing = [c for c in CORE_COLUMNS if c not in names]
        if missing:
            raise RecordingError(f"{str(p)!r} is not a stroke log: no column {missing[0]!r}")
        n_cyl = header.get("cylinders")
        if n_cyl is None:
            raise RecordingError(f"{str(p)!r} does not say how many cylinders the engine has")
        self.cylinders: int | None = int(n_cyl)
        known = set(CORE_COLUMNS) | set(OPTIONAL_QUANTITIES)
        extra_names = header.get("extra") or [n for n in names if n not in known]
        self._carried = [n for n in OPTIONAL_QUANTITIES if n in names] + [
            n for n in extra_names if n in names
        ]
        self.source_format = "strokelog"
        self.recorded_format = str(header.get("source_format", ""))

    def chunks(self) -> Iterator[StrokeChunk]:
        """The strokes, batch by batch."""
        from hil.recording import RecordingError
        from hil.recording.mapping import CORE_COLUMNS

        columns = [*CORE_COLUMNS, *self._carried]
        try:
            batches = self._file.iter_batches(batch_size=self.chunk_strokes, columns=columns)
            for batch in batches:

                def col(name: str, dtype: Any, b: Any = batch) -> NDArray[Any]:
                    c = b.column(b.schema.get_field_index(name))
                    return np.asarray(c.to_numpy(zero_copy_only=False), dtype=dtype)

                valid = col("valid", np.bool_)
                yield StrokeChunk(
                    k=col("k", np.int64),
                    t_s=col("t_s", np.float64),
                    torque=np.where(valid, col("torque_nm", np.float64), math.nan),
                    air=np.where(valid, col("air_mg", np.float64), math.nan),
                    rpm=col("rpm", np.float64),
                    valid=valid,
                    segment=col("segment", np.int64),
                    extra={n: col(n, np.float64) for n in self._carried},
                )
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(
                f"{str(self.path)!r}: cannot read the stroke log: {_one_line(exc)}"
            ) from None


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


class RecordingSource(StrokeLogArraySource):
    """A time-based recording (``hil import``'s formats), imported, then served in chunks.

    Parameters
    ----------
    path : path
        ME7Logger CSV, any CSV, MDF, or a CAN log with a user DBC.
    mapping : ImportMapping
        Channels, units, engine (:func:`hil.recording.load_mapping`).
    dbc : path, optional
        DBC of a CAN log.
    """

    def __init__(
        self,
        path: str | Path,
        mapping: Any,
        dbc: str | Path | None = None,
        chunk_strokes: int = CHUNK_STROKES,
    ) -> None:
        from hil.recording import import_recording

        log, summary = import_recording(path, mapping, dbc=dbc)
        super().__init__(log, chunk_strokes, summary.source_format)
        self.summary = summary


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
    """

    def __init__(self, cfg: HilConfig) -> None:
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
        self.strokes = 0
        self.missing_torque = 0
        self.missing_air = 0
        self._d2 = _BlockSum()
        self._e2 = _BlockSum()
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
        fin = est_all[np.isfinite(est_all)]
        self._d2.add(fin * fin)
        if fin.size:
            absd = np.abs(est_all)
            i = int(np.nanargmax(absd))
            if absd[i] > self.max_abs:
                self.max_abs = float(absd[i])
                self.max_at = offset + s0 + i
        err = v_all - ud_all
        err = err[np.isfinite(err)]
        self._e2.add(err * err)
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
    for cfg in cfgs:
        if source.cylinders is not None and source.cylinders != cfg.nominal.cylinders:
            raise ConfigError(
                f"the log is of a {source.cylinders}-cylinder engine: set nominal.cylinders = "
                f"{source.cylinders} (and a nominal model for it)"
            )
    observers = [ObserverStream(cfg) for cfg in cfgs]
    sink_list = list(sinks) + [None] * (len(cfgs) - len(sinks))
    max_k: list[int | None] = [None] * len(cfgs)
    max_t: list[float | None] = [None] * len(cfgs)
    strokes = invalid = chunks = 0
    seg_top = -1
    t_first = t_last = math.nan
    rpm_lo, rpm_hi = math.inf, -math.inf
    for chunk in source.chunks():
        start = strokes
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
            res = obs.push(chunk.torque, chunk.air)
            if sink is not None:
                sink(chunk, res)
            if obs.max_at != before:  # the largest |d̂| so far lies in this chunk
                j = obs.max_at - start
                max_k[i] = int(chunk.k[j])
                t = float(chunk.t_s[j])
                max_t[i] = t if math.isfinite(t) else None
    if strokes == 0:
        raise ReplayError("the log holds no strokes")
    reports = []
    for i, obs in enumerate(observers):
        if not obs.started:
            raise ReplayError("no stroke of the log has both a torque and an air value")
        reports.append(
            StreamReport(
                source_format=source.source_format,
                cylinders=source.cylinders,
                strokes=strokes,
                segments=seg_top + 1,
                strokes_invalid=invalid,
                frames_rejected=source.frames_rejected,
                duration_s=(t_last - t_first) if math.isfinite(t_first) else None,
                rpm_min=rpm_lo if math.isfinite(rpm_lo) else None,
                rpm_max=rpm_hi if math.isfinite(rpm_hi) else None,
                rms_disturbance_mg=obs.rms_disturbance_mg,
                max_disturbance_mg=obs.max_disturbance_mg,
                max_disturbance_k=max_k[i],
                max_disturbance_t_s=max_t[i],
                rms_equivalent_input_error_mg=obs.rms_equivalent_input_error_mg,
                missing_torque_strokes=obs.missing_torque,
                missing_air_strokes=obs.missing_air,
                observer_restarts=obs.restarts,
                supervision=source.supervision,
                assembly=source.assembly,
                chunks=chunks,
            )
        )
    return reports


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
        table = pa.table({n: pa.array(c) for n, c in cols.items()})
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
                "(see README, Replay your own engine logs)"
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
