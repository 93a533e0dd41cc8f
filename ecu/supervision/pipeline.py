"""The one receive pipeline: decode → supervise → assemble.

The ECU application and the replay of a recorded log both use it, so a log is read exactly
as the ECU reads the bus. Nothing here raises on bad data: a frame that fails a check is
counted (in the supervisor's statistics and :attr:`ReceivePipeline.rejected`) and dropped.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Protocol

import can

from ecu.bus.codec import DecodedFrame, FrameCodec
from ecu.bus.frames import EngineAir, EngineTorque, TorqueRequest
from ecu.config import EcuConfig
from ecu.frozen import fast_frozen_init, frozen_builder
from ecu.supervision.assembler import StrokeAssembler, StrokeRecord
from ecu.supervision.supervisor import FrameSupervisor, Verdict

_NO_RECORDS: list[StrokeRecord] = []


class InputCodec(Protocol):
    """What the pipeline needs of a codec: :class:`~ecu.bus.codec.FrameCodec` on the
    project's matrix, :class:`~ecu.bus.matrix.MappedCodec` on a user's."""

    def decode_inputs(self, msg: can.Message) -> tuple[DecodedFrame, ...]: ...


@fast_frozen_init
@dataclass(frozen=True, slots=True)
class Received:
    """What one received frame gave.

    Attributes
    ----------
    frame : DecodedFrame
        The (last) decoded frame; its status tells what was wrong, if anything.
    accepted : bool
        The frame passed decoding and supervision (every input it carried).
    records : list of StrokeRecord
        Strokes this frame completed (or forced out), in order.
    request : TorqueRequest or None
        An accepted torque request (its target stroke as on the wire).
    """

    frame: DecodedFrame
    accepted: bool
    records: list[StrokeRecord]
    request: TorqueRequest | None = None


_received = frozen_builder(Received)
"""``Received(frame, accepted, records, request)``, all given, without the frozen
``__init__`` (the hot path)."""

_ACCEPT = Verdict.ACCEPT
_ACCEPT_AFTER_LOSS = Verdict.ACCEPT_AFTER_LOSS
assert {v for v in Verdict if v.accepted} == {_ACCEPT, _ACCEPT_AFTER_LOSS}


class ReceivePipeline:
    """Frames in, one :class:`StrokeRecord` per stroke out.

    Parameters
    ----------
    cfg : EcuConfig
        Timeouts, counter window and reorder window.
    codec : FrameCodec
        The codec of the CAN matrix.
    requests : bool
        Supervise ``TorqueRequest`` too (the ECU does; an engine log's replay does not).
    """

    def __init__(self, cfg: EcuConfig, codec: InputCodec, *, requests: bool = True) -> None:
        timeouts = {
            EngineTorque.NAME: cfg.torque_timeout_strokes,
            EngineAir.NAME: cfg.air_timeout_strokes,
        }
        if requests:
            timeouts[TorqueRequest.NAME] = cfg.request_timeout_strokes
        self.codec = codec
        self.supervisor = FrameSupervisor(timeouts, max_delta=cfg.max_counter_delta)
        self.assembler = StrokeAssembler(reorder_window=cfg.reorder_window)
        self._received: dict[str, int] = {}  # (a plain dict: half the time of a Counter)
        self.rejected = 0
        self._check = self.supervisor.check
        self._put = self.assembler.put
        self._watched = frozenset(timeouts)
        # The project's own matrix: one frame per message, decoded directly (what
        # FrameCodec.decode_inputs does, without the tuple).
        self._decode_one = (
            codec.decode
            if isinstance(codec, FrameCodec)
            and type(codec).decode_inputs is FrameCodec.decode_inputs
            else None
        )

    @property
    def received(self) -> Counter[str]:
        """Frames received, by message name (unknown ids by their hex id)."""
        return Counter(self._received)

    def push(self, msg: can.Message, t_ns: int) -> Received:
        """Decode, supervise and assemble one frame received at ``t_ns``."""
        if self._decode_one is not None:
            return self._one(self._decode_one(msg), t_ns)
        frames = self.codec.decode_inputs(msg)
        if len(frames) == 1:
            return self._one(frames[0], t_ns)
        records: list[StrokeRecord] = []
        request = None
        accepted = True
        for f in frames:  # a user's message may carry torque, air and speed at once
            got = self._one(f, t_ns)
            records += got.records
            request = got.request or request
            accepted = accepted and got.accepted
        return _received(frames[-1], accepted, records, request)

    def _one(self, frame: DecodedFrame, t_ns: int) -> Received:
        name = frame.name
        key = name or f"0x{frame.arbitration_id:x}"
        counts = self._received
        counts[key] = counts.get(key, 0) + 1
        if name not in self._watched:
            return _received(frame, False, _NO_RECORDS, None)  # not an input (e.g. our own)
        verdict = self._check(frame, self.assembler.next_stroke)
        if verdict is not _ACCEPT and verdict is not _ACCEPT_AFTER_LOSS:
            self.rejected += 1
            return _received(frame, False, _NO_RECORDS, None)
        value = frame.value
        if isinstance(value, EngineAir):  # (StrokeAssembler.add_air / add_torque)
            recs = self._put(value.stroke, t_ns, False, value.air_mg, value.rpm)
            return _received(frame, True, recs, None)
        if isinstance(value, EngineTorque):
            recs = self._put(value.stroke, t_ns, True, value.torque_nm, value.cylinder)
            return _received(frame, True, recs, None)
        if isinstance(value, TorqueRequest):
            return _received(frame, True, _NO_RECORDS, value)
        return _received(frame, False, _NO_RECORDS, None)

    def flush(self) -> list[StrokeRecord]:
        """Emit the oldest open stroke as it is (its pairing deadline passed)."""
        return self.assembler.flush()

    def drain(self) -> list[StrokeRecord]:
        """Emit every open stroke (the end of a log)."""
        out: list[StrokeRecord] = []
        while rest := self.assembler.flush():
            out += rest
        return out

    def oldest_open_t_ns(self) -> int | None:
        """Receipt time of the first frame of the oldest open stroke."""
        return self.assembler.oldest_open_t_ns()
