"""The one receive pipeline: decode → supervise → assemble.

The ECU application and the replay of a recorded log both use it, so a log is read exactly
as the ECU reads the bus. Nothing here raises on bad data: a frame that fails a check is
counted (in the supervisor's statistics and :attr:`ReceivePipeline.rejected`) and dropped.
"""

from __future__ import annotations

from collections import Counter
from typing import NamedTuple, Protocol

import can

from ecu.bus.codec import DecodedFrame
from ecu.bus.frames import EngineAir, EngineTorque, TorqueRequest
from ecu.config import EcuConfig
from ecu.supervision.assembler import StrokeAssembler, StrokeRecord
from ecu.supervision.supervisor import FrameSupervisor, Verdict

_NO_RECORDS: list[StrokeRecord] = []


class InputCodec(Protocol):
    """What the pipeline needs of a codec: :class:`~ecu.bus.codec.FrameCodec` on the
    project's matrix, :class:`~ecu.bus.matrix.MappedCodec` on a user's."""

    def decode_inputs(self, msg: can.Message) -> tuple[DecodedFrame, ...]: ...


class Received(NamedTuple):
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
        self._watched = frozenset(timeouts)

    @property
    def received(self) -> Counter[str]:
        """Frames received, by message name (unknown ids by their hex id)."""
        return Counter(self._received)

    def push(self, msg: can.Message, t_ns: int) -> Received:
        """Decode, supervise and assemble one frame received at ``t_ns``."""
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
        return Received(frames[-1], accepted, records, request)

    def _one(self, frame: DecodedFrame, t_ns: int) -> Received:
        name = frame.name
        key = name or f"0x{frame.arbitration_id:x}"
        counts = self._received
        counts[key] = counts.get(key, 0) + 1
        if name not in self._watched:
            return Received(frame, False, _NO_RECORDS)  # not an input (e.g. our own)
        verdict = self.supervisor.check(frame, self.assembler.next_stroke)
        if verdict is not Verdict.ACCEPT and verdict is not Verdict.ACCEPT_AFTER_LOSS:
            self.rejected += 1
            return Received(frame, False, _NO_RECORDS)
        value = frame.value
        if isinstance(value, EngineAir):
            recs = self.assembler.add_air(value.stroke, value.air_mg, value.rpm, t_ns)
            return Received(frame, True, recs)
        if isinstance(value, EngineTorque):
            recs = self.assembler.add_torque(value.stroke, value.torque_nm, value.cylinder, t_ns)
            return Received(frame, True, recs)
        if isinstance(value, TorqueRequest):
            return Received(frame, True, _NO_RECORDS, value)
        return Received(frame, False, _NO_RECORDS)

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
