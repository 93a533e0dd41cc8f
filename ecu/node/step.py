"""What a node application hands its runner: the frames to send, typed."""

from __future__ import annotations

from dataclasses import dataclass

import can

from ecu.control import ControllerOutput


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
