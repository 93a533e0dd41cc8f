"""CAN logs of the project's matrix: their frames, checked, and their strokes in chunks
through the ECU's own receive pipeline.

python-can (and the codec and pipeline, which import it) are imported when a CAN log is
read: python-can imports asammdf and with it pandas where they are installed (some 70 MB
that a replay of a stroke log or of a time-based recording does without).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import warnings
from collections.abc import Generator, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ecu.bus.frames import EngineTorque
from ecu.errors import one_line
from ecu.extras import require
from ecu.segments import SegmentCounter
from hil.config import HilConfig
from hil.logfiles import ReplayError, check_log_path, library_notes, notes_said
from hil.stream.chunks import CHUNK_STROKES, StrokeChunk

if TYPE_CHECKING:
    import can

    from ecu.supervision.assembler import StrokeRecord
    from ecu.supervision.pipeline import ReceivePipeline


def iter_frames(path: str | Path) -> Generator[can.Message, None, None]:
    """The frames of a log in file order, error frames skipped.

    Raises
    ------
    ReplayError
        One line: no such file, a format python-can does not read, a damaged file, no
        frames, a frame with a non-finite timestamp.
    """
    p = check_log_path(path)
    if p.suffix.lower() == ".mf4":
        require("asammdf", "mdf", f"reading {p.name}")
    import can  # deferred: see the module's docstring

    frames = 0
    with library_notes("can") as said:  # python-can's complaints: said once, below
        try:
            reader = can.LogReader(str(p))
        except Exception as exc:
            raise ReplayError(
                f"log {str(p)!r} is not a readable {p.suffix} file: {one_line(exc)}"
            ) from None
        with reader:
            it = iter(reader)
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    break
                except Exception as exc:  # a damaged file: the readers raise many kinds
                    raise ReplayError(
                        f"log {str(p)!r} is not a readable {p.suffix} file: {one_line(exc)}"
                    ) from None
                if msg.is_error_frame:
                    continue
                frames += 1
                if not math.isfinite(msg.timestamp):
                    raise ReplayError(
                        f"log {str(p)!r}: frame {frames} has a non-finite timestamp "
                        f"({msg.timestamp})"
                    )
                yield msg
    if frames == 0:
        raise ReplayError(f"log {str(p)!r} holds no frames{notes_said(said, 'python-can')}")
    if said:
        warnings.warn(
            f"python-can skipped what it could not read of {p.name}{notes_said(said, 'first')}",
            stacklevel=2,
        )


def probe_can_cylinders(path: str | Path, frames: int = 4000) -> int | None:
    """The engine's cylinder count as a CAN log of the project's matrix shows it: the
    highest ``EngineTorque.Cylinder`` among the first ``frames`` frames (the firing order
    visits every cylinder within one cycle); None when none is found or unreadable."""
    from ecu.bus.codec import FrameCodec  # deferred with python-can

    codec = FrameCodec()
    top = 0
    try:
        with contextlib.closing(iter_frames(path)) as it:
            for msg in itertools.islice(it, frames):
                v = codec.decode(msg).value
                if isinstance(v, EngineTorque):
                    top = max(top, int(v.cylinder))
    except Exception:  # unreadable: the replay says why
        return None
    return top or None


class CanLogSource:
    """A CAN log of the project's matrix, frame by frame through the ECU's receive pipeline.

    The frames of :func:`iter_frames` (or those given) go to the pipeline with their
    timestamps in ns; ``t_s`` counts from the first stroke with a time. The pipeline's
    counts are those of the frames read so far after each chunk, complete once the chunks
    have been iterated.

    Parameters
    ----------
    log : path or iterable of can.Message
        A log python-can reads (.blf, .asc, .log, .csv, .trc, …), or its frames.
    cfg : HilConfig
        ``ecu.*`` (timeouts, counter window, reorder window).
    chunk_strokes : int
        Strokes per chunk.
    """

    source_format = "can"

    def __init__(
        self,
        log: str | Path | Iterable[can.Message],
        cfg: HilConfig,
        chunk_strokes: int = CHUNK_STROKES,
    ) -> None:
        self.path = Path(log) if isinstance(log, str | Path) else None
        self._frames = None if isinstance(log, str | Path) else log
        self.cfg = cfg
        self.chunk_strokes = max(1, int(chunk_strokes))
        self.cylinders: int | None = None
        self.frames = 0
        self.frames_rejected = 0
        self.supervision: dict[str, dict[str, int]] = {}
        self.assembly: dict[str, int] = {}

    def _counts(self, pipeline: ReceivePipeline) -> None:
        self.frames_rejected = pipeline.rejected
        self.supervision = pipeline.supervisor.stats()
        self.assembly = pipeline.assembler.stats.as_dict()

    def chunks(self) -> Iterator[StrokeChunk]:
        """The strokes, chunk by chunk. Raises ReplayError with one line."""
        from ecu.bus.codec import FrameCodec  # deferred with python-can
        from ecu.supervision.pipeline import ReceivePipeline

        frames: Iterable[can.Message] = (
            iter_frames(self.path) if self.path is not None else (self._frames or ())
        )
        pipeline = ReceivePipeline(self.cfg.ecu, FrameCodec(), requests=False)
        cut = _Emitter()
        records: list[StrokeRecord] = []
        size = self.chunk_strokes
        self.frames = 0
        it = iter(frames)
        try:
            for msg in it:
                if msg.is_error_frame:
                    continue
                self.frames += 1
                t = msg.timestamp
                got = pipeline.push(msg, round(t * 1e9) if math.isfinite(t) else 0).records
                if got:
                    records += got
                    if len(records) >= size:
                        head, records = records[:size], records[size:]
                        self._counts(pipeline)
                        yield cut(head)
        finally:
            close = getattr(it, "close", None)  # a reader stopped early: the file closed now
            if close is not None:
                close()
        records += pipeline.drain()
        self._counts(pipeline)
        while records:
            head, records = records[:size], records[size:]
            yield cut(head)
        if cut.strokes == 0:
            raise ReplayError("the log holds no EngineTorque/EngineAir frames")
        self.cylinders = cut.top_cylinder or None


class _Emitter:
    """Stroke records as chunks: times from the first stroke with one, segments numbered
    over the whole log, the highest cylinder seen."""

    def __init__(self) -> None:
        self.segments = SegmentCounter()
        self.t0: float | None = None
        self.top_cylinder = 0
        self.strokes = 0

    def __call__(self, recs: Sequence[StrokeRecord]) -> StrokeChunk:
        nan = math.nan
        torque = np.array([nan if r.torque is None else r.torque for r in recs])
        air = np.array([nan if r.air is None else r.air for r in recs])
        t_abs = np.array([nan if r.t_ns is None else r.t_ns / 1e9 for r in recs])
        cyl = [r.cylinder for r in recs if r.cylinder is not None]
        if cyl:
            self.top_cylinder = max(self.top_cylinder, max(cyl))
        if self.t0 is None:
            fin = np.flatnonzero(np.isfinite(t_abs))
            if fin.size:
                self.t0 = float(t_abs[fin[0]])
        valid = np.isfinite(torque) & np.isfinite(air)
        self.strokes += len(recs)
        return StrokeChunk(
            k=np.array([r.k for r in recs], dtype=np.int64),
            t_s=t_abs - (self.t0 or 0.0),
            torque=torque,
            air=air,
            rpm=np.array([nan if r.rpm is None else r.rpm for r in recs]),
            valid=valid,
            segment=self.segments(valid),
        )
