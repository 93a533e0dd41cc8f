"""What a node application hands its runner: the frames to send, typed."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from ecu.control import ControllerOutput
from ecu.frozen import frozen_builder


@dataclass(frozen=True, slots=True)
class Outgoing:
    """A frame to send.

    Attributes
    ----------
    msg : can.Message
        The encoded frame.
    t_ref_ns : int
        Receipt time (``perf_counter_ns``) of the last frame it needed, for the latency
        figure; 0 when it answers no frame.
    """

    msg: can.Message
    t_ref_ns: int = 0


@dataclass(frozen=True, slots=True)
class Step:
    """A node's answer to one received frame or timer tick."""

    frames: tuple[Outgoing, ...] = ()


@dataclass(frozen=True, slots=True)
class EcuStep(Step):
    """The ECU's answer: the controller's output for each stroke it closed, and the frames
    (``ThrottleAirCommand`` and ``EcuStatus`` per stroke)."""

    outputs: tuple[ControllerOutput, ...] = ()


IDLE = EcuStep()
"""Nothing to do."""

outgoing = frozen_builder(Outgoing)
"""``Outgoing(msg, t_ref_ns)``, both given, without the frozen ``__init__`` (hot path)."""

ecu_step = frozen_builder(EcuStep)
"""``EcuStep(frames, outputs)``, both given, without the frozen ``__init__`` (hot path)."""

_MSG = Outgoing.__dict__["msg"]  # the slot behind Outgoing.msg
_T_REF = Outgoing.__dict__["t_ref_ns"]


class _Deferred(Outgoing):
    """An :class:`Outgoing` whose frame is packed when its ``msg`` is first read: a runner
    reads it only when the frames before it have been handed to ``send``."""

    __slots__ = ("_frame", "_pack")

    _frame: Any
    _pack: Callable[[Any], can.Message]

    @property
    def msg(self) -> can.Message:
        try:
            return _MSG.__get__(self, Outgoing)  # type: ignore[no-any-return]
        except AttributeError:
            m = self._pack(self._frame)
            _MSG.__set__(self, m)
            return m


_D_FRAME = _Deferred.__dict__["_frame"]
_D_PACK = _Deferred.__dict__["_pack"]
_new = object.__new__


def deferred(pack: Callable[[Any], can.Message], frame: Any, t_ref_ns: int = 0) -> Outgoing:
    """An :class:`Outgoing` of ``pack(frame)``, packed when its ``msg`` is first read.

    For a frame that no latency waits for (the ECU's status): in a step's frames after the
    command, it is packed after the command was handed to ``send``, not before. ``pack``
    runs at most once; its result is what ``msg`` then always gives (the frame, its E2E
    alive counter included, is the one an eager ``pack`` would have made at that moment).
    """
    o = _new(_Deferred)
    _T_REF.__set__(o, t_ref_ns)
    _D_FRAME.__set__(o, frame)
    _D_PACK.__set__(o, pack)
    return o
