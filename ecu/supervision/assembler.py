"""Pairing the frames of one stroke: ``EngineTorque(k)`` with ``EngineAir(k)``.

The assembler emits one :class:`StrokeRecord` per stroke, in order, without gaps: a
stroke whose frames never came is emitted with its values missing, so the controller is
stepped exactly once per crank event. StrokeIndex travels mod 2^16 and is unwrapped
against the stroke expected next.

A stroke is emitted when both frames are in, when a frame ``reorder_window`` or more
strokes later arrives (so frames up to that far out of order still pair), or when the node
calls :meth:`StrokeAssembler.flush` because its wall-time pairing deadline passed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

from ecu.bus.frames import STROKE_WRAP as WRAP

HALF = WRAP // 2


def unwrap(raw: int, reference: int) -> int:
    """The k ≡ ``raw`` (mod 2^16) nearest to ``reference``.

    Examples
    --------
    >>> from ecu.supervision import unwrap
    >>> unwrap(3, 65534), unwrap(65535, 2)  # across the wrap, both ways
    (65539, -1)
    """
    return reference + ((raw - reference + HALF) % WRAP) - HALF


class StrokeRecord(NamedTuple):
    """The measurements of stroke k.

    Attributes
    ----------
    k : int
        Unwrapped stroke index.
    torque : float or None
        Indicated torque of segment k−1 → k, N·m (None: missing).
    air : float or None
        Throttle air of the segment, mg (None: missing).
    rpm : float or None
        Engine speed, rev/min.
    cylinder : int or None
        Cylinder of the power stroke.
    t_ns : int or None
        Receipt time (``perf_counter_ns``) of the last frame that made the record.
    """

    k: int
    torque: float | None
    air: float | None
    rpm: float | None
    cylinder: int | None
    t_ns: int | None

    @property
    def complete(self) -> bool:
        """Both frames present."""
        return self.torque is not None and self.air is not None


@dataclass(slots=True)
class _Partial:
    torque: float | None = None
    air: float | None = None
    rpm: float | None = None
    cylinder: int | None = None
    t_ns: int | None = None


@dataclass
class AssemblerStats:
    """Counts of what the assembler coped with."""

    emitted: int = 0
    incomplete: int = 0
    missing: int = 0
    duplicates: int = 0
    late: int = 0
    out_of_order: int = 0
    resyncs: int = 0
    wraps: int = 0

    def as_dict(self) -> dict[str, int]:
        """Plain dict for JSON."""
        return dict(self.__dict__)


@dataclass
class StrokeAssembler:
    """Pairs torque and air frames per stroke.

    Parameters
    ----------
    reorder_window : int
        A frame this many strokes ahead of the oldest open stroke forces it out.
    max_gap : int
        A jump of more strokes than this is a resynchronisation, not a gap to fill.
    """

    reorder_window: int = 2
    max_gap: int = 64
    stats: AssemblerStats = field(default_factory=AssemblerStats)
    _next: int | None = None
    _pending: dict[int, _Partial] = field(default_factory=dict)

    @property
    def next_stroke(self) -> int | None:
        """The stroke to be emitted next."""
        return self._next

    def unwrap(self, raw: int) -> int:
        """Unwrap a StrokeIndex against the stroke expected next."""
        ref = self._next if self._next is not None else raw
        return unwrap(raw, ref)

    def add_torque(
        self, raw_index: int, torque: float, cylinder: int | None, t_ns: int
    ) -> list[StrokeRecord]:
        """An ``EngineTorque`` frame (values already validated)."""
        return self._put(raw_index, t_ns, True, torque, cylinder)

    def add_air(
        self, raw_index: int, air: float, rpm: float | None, t_ns: int
    ) -> list[StrokeRecord]:
        """An ``EngineAir`` frame (values already validated)."""
        return self._put(raw_index, t_ns, False, air, rpm)

    def flush(self) -> list[StrokeRecord]:
        """Emit the oldest open stroke as it is (its pairing deadline has passed), and every
        stroke after it that is complete: a stroke whose frames were all lost costs only the
        pairing deadline, not a second stroke waiting behind it."""
        if self._next is None or not self._pending:
            return []
        out = [self._emit()]
        while (head := self._pending.get(self._next)) is not None and (
            head.torque is not None and head.air is not None
        ):
            out.append(self._emit())
        return out

    def oldest_open_t_ns(self) -> int | None:
        """Receipt time of the first frame of the oldest stroke waiting (the stroke expected
        next, or — when none of its frames came — the earliest one behind it)."""
        if self._next is None or not self._pending:
            return None
        p = self._pending.get(self._next)
        if p is not None:
            return p.t_ns
        times = [q.t_ns for q in self._pending.values() if q.t_ns is not None]
        return min(times) if times else None

    # -- internals ------------------------------------------------------------------------
    def _put(
        self, raw: int, t_ns: int, torque_frame: bool, value: float, extra: Any
    ) -> list[StrokeRecord]:
        """A torque frame (``torque_frame``; ``value`` the torque, ``extra`` the cylinder)
        or an air frame (``value`` the air, ``extra`` the rpm) of stroke index ``raw``."""
        if self._next is None:
            self._next = raw
        k = unwrap(raw, self._next)
        out: list[StrokeRecord] = []
        if k < self._next:
            self.stats.late += 1
            return out
        pending = self._pending
        if k - self._next > self.max_gap:
            # Too far to fill with missing strokes: emit what is open and start again at k.
            for j in sorted(pending):
                self._next = j
                out.append(self._emit())
            self.stats.resyncs += 1
            self._next = k
        for j in pending:
            if j > k:
                self.stats.out_of_order += 1
                break
        p = pending.get(k)
        if p is None:
            p = pending[k] = _Partial()
        if (p.torque if torque_frame else p.air) is not None:
            self.stats.duplicates += 1
            return out
        if torque_frame:
            p.torque, p.cylinder = value, extra
        else:
            p.air, p.rpm = value, extra
        if p.t_ns is None or t_ns > p.t_ns:
            p.t_ns = t_ns
        # Emit in order: complete strokes, and strokes a later frame has overtaken.
        while pending:
            nxt = self._next
            head = pending.get(nxt)
            if (head is not None and head.torque is not None and head.air is not None) or (
                max(pending) - nxt >= self.reorder_window
            ):
                out.append(self._emit())
            else:
                break
        return out

    def _emit(self) -> StrokeRecord:
        assert self._next is not None
        k = self._next
        p = self._pending.pop(k, None) or _Partial()
        torque, air = p.torque, p.air
        rec = StrokeRecord(k, torque, air, p.rpm, p.cylinder, p.t_ns)
        stats = self.stats
        stats.emitted += 1
        if k and k % WRAP == 0:
            stats.wraps += 1
        if torque is None or air is None:  # (not rec.complete)
            if torque is None and air is None:
                stats.missing += 1
            else:
                stats.incomplete += 1
        self._next = k + 1
        return rec
