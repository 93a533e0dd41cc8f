"""Chunks of strokes: what every streamed source yields and the observer takes."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, fields
from typing import Final, Protocol

import numpy as np
from numpy.typing import NDArray

from ecu.errors import ConfigError
from hil.config import HilConfig

Array = NDArray[np.float64]

CHUNK_STROKES: Final[int] = 16_384
"""Strokes per chunk by default: some 3 MB of stroke records and arrays (larger chunks
fragment the heap more than they save in calls: at 65 536 the peak is 30 MB higher)."""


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

    def head(self, n: int) -> StrokeChunk:
        """The first ``n`` strokes (views)."""
        return taken(self, slice(0, n))


class StrokeSource(Protocol):
    """A log read as chunks of strokes; the counts are complete once iterated."""

    source_format: str
    cylinders: int | None
    frames_rejected: int
    supervision: dict[str, dict[str, int]]
    assembly: dict[str, int]

    def chunks(self) -> Iterator[StrokeChunk]: ...


def check_cylinders(source: StrokeSource, cfgs: Sequence[HilConfig]) -> None:
    """The log's engine must have the nominal model's cylinder count (else a ConfigError)."""
    for cfg in cfgs:
        if source.cylinders is not None and source.cylinders != cfg.nominal.cylinders:
            raise ConfigError(
                f"the log is of a {source.cylinders}-cylinder engine: set nominal.cylinders = "
                f"{source.cylinders} (and a nominal model for it)"
            )


def joined(parts: Sequence[StrokeChunk]) -> StrokeChunk:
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


def taken(c: StrokeChunk, s: slice) -> StrokeChunk:
    """The strokes ``s`` of a chunk (views)."""
    cols = {f.name: getattr(c, f.name)[s] for f in fields(StrokeChunk) if f.name != "extra"}
    return StrokeChunk(**cols, extra={n: v[s] for n, v in c.extra.items()})
