"""``hil replay --to-bus``: a log's input frames sent onto a bus, at their recorded times or
one crank event per stroke."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import can

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EngineAir, EngineTorque
from ecu.bus.message import BusMessage
from ecu.errors import ConfigError
from ecu.model import stroke_period_s
from ecu.supervision import unwrap
from hil.logfiles import ReplayError
from hil.replay.golden import INPUTS


def replay_to_bus(
    bus: can.BusABC,
    msgs: Sequence[can.Message],
    *,
    timing: str = "original",
    rpm: float = 1500.0,
    speed: float = 1.0,
    names: Sequence[str] = INPUTS,
) -> int:
    """Send the log's input frames (plant and TCU) onto ``bus``; return how many.

    ``original`` keeps the recorded gaps between frames; ``stroke`` sends each crank event's
    frames at ``k · T`` with T the stroke period at ``rpm``. ``speed`` divides the time.
    """
    if not (math.isfinite(speed) and speed > 0.0):
        raise ConfigError(f"--speed must be a positive number, got {speed}")
    codec = FrameCodec()
    chosen = [(m, codec.decode(m)) for m in msgs]
    chosen = [(m, f) for m, f in chosen if f.name in names]
    if not chosen:
        raise ReplayError("the log holds no frames to replay")
    period = stroke_period_s(rpm) / speed
    t0_log = chosen[0][0].timestamp
    last_k: int | None = None  # the last crank event sent, for unwrapping
    k0 = 0
    t_start = time.perf_counter()
    sent = 0
    for msg, frame in chosen:
        event = frame.value
        if timing == "original":
            due = (msg.timestamp - t0_log) / speed
        elif isinstance(event, EngineTorque | EngineAir):
            k = event.stroke if last_k is None else unwrap(event.stroke, last_k)
            if last_k is None:
                k0 = k
            last_k = k
            due = (k - k0) * period
        else:
            due = time.perf_counter() - t_start  # requests go out with the last event
        delay = due - (time.perf_counter() - t_start)
        if delay > 0:
            time.sleep(delay)
        out = BusMessage(
            arbitration_id=msg.arbitration_id,
            data=msg.data,
            dlc=msg.dlc,
            is_extended_id=msg.is_extended_id,
        )
        bus.send(out)
        sent += 1
    return sent
