"""Streaming replay: a log of any length through the observer in chunks, in bounded memory.

A log is read as a stream of :class:`StrokeChunk` (16 384 strokes each by default) and the
observer runs over one chunk at a time with its state carried from one chunk to the next;
``hil replay`` and ``hil fleet`` both replay this way.

- **sources** — CAN logs of the project's matrix (:class:`CanLogSource`, frame by frame
  through the ECU's own receive pipeline: :mod:`hil.stream.canlog`), stroke logs
  (``.parquet``, :class:`StrokeLogSource`, read in record batches) and time-based
  recordings (:class:`RecordingSource`, imported as they are read:
  :mod:`hil.stream.sources`); :func:`open_source` picks one by the file
  (:mod:`hil.stream.logs`);
- **the observer** — :class:`ObserverStream` (:mod:`hil.stream.observer`), the per-stroke
  :class:`~ecu.control.DisturbanceObserver` vectorised over runs of strokes, bit for bit
  the same for any chunk size;
- **ranges** — :func:`replay_range` and :func:`merge_ranges` (:mod:`hil.stream.ranges`):
  the figures of a log from those of its stroke ranges observed apart, exactly
  (``hil fleet --split-strokes``; :func:`restart_points` says where to cut);
- **the series** — :class:`SeriesWriter` (:mod:`hil.stream.series`), ``--series`` written
  chunk by chunk.
"""

from __future__ import annotations

from hil.stream.canlog import CanLogSource, iter_frames, probe_can_cylinders
from hil.stream.chunks import CHUNK_STROKES, StrokeChunk, StrokeSource
from hil.stream.logs import open_source, replay_stream
from hil.stream.observer import ChunkResult, ObserverStream
from hil.stream.ranges import (
    ObserverPart,
    RangeResult,
    SeriesSink,
    StreamReport,
    TorqueOf,
    merge_ranges,
    replay_range,
    replay_source,
    restart_points,
)
from hil.stream.series import SeriesWriter, series_columns
from hil.stream.sources import RecordingSource, StrokeLogArraySource, StrokeLogSource

__all__ = [
    "CHUNK_STROKES",
    "CanLogSource",
    "ChunkResult",
    "ObserverPart",
    "ObserverStream",
    "RangeResult",
    "RecordingSource",
    "SeriesSink",
    "SeriesWriter",
    "StreamReport",
    "StrokeChunk",
    "StrokeLogArraySource",
    "StrokeLogSource",
    "StrokeSource",
    "TorqueOf",
    "iter_frames",
    "merge_ranges",
    "open_source",
    "probe_can_cylinders",
    "replay_range",
    "replay_source",
    "replay_stream",
    "restart_points",
    "series_columns",
]
