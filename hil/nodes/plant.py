"""The plant node: at each crank event k it runs segment k and reports it.

Segment k runs with the command whose ``TargetStroke`` is k, sent by the ECU after event
k−1. If that command has not arrived when the segment must run, the plant holds the last
command and counts a deadline miss; a command that arrives after its segment has run is
late and is dropped.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import can

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EngineAir, EngineTorque, ThrottleAirCommand
from ecu.node.step import Step
from ecu.report import Report
from ecu.supervision import unwrap
from hil.config import FaultConfig
from hil.plants import Plant

_IDLE = Step()


@dataclass
class PlantReport(Report):
    """What the plant node counted (``hil plant --json``; part of the bench report)."""

    strokes: int = 0
    deadline_misses: int = 0
    late_commands: int = 0
    commands_rejected: dict[str, int] = field(default_factory=dict)
    frames_sent: dict[str, int] = field(default_factory=dict)
    frames_received: dict[str, int] = field(default_factory=dict)
    faults_injected: dict[str, int] = field(default_factory=dict)
    elapsed_s: float | None = None


class PlantApplication:
    """A plant model speaking CAN.

    Parameters
    ----------
    plant : Plant
        The engine model (already in its initial state).
    initial_air : float
        The air of the first segment, mg (the plant's steady operating point).
    codec : FrameCodec
        Shared codec.
    faults : FaultConfig, optional
        Frames to drop or corrupt.
    first_stroke : int
        Stroke index of the plant's segment 0 (a plant taking over from a log).
    keep_series : bool
        Keep the torque and air of every segment (False: only the last, for long soaks).
    """

    def __init__(
        self,
        plant: Plant,
        initial_air: float,
        codec: FrameCodec,
        faults: FaultConfig | None = None,
        *,
        first_stroke: int = 0,
        keep_series: bool = True,
    ) -> None:
        self.plant = plant
        self.keep_series = keep_series
        self.last_torque = 0.0
        self.first_stroke = first_stroke
        self.faults = faults or FaultConfig()
        self.injected: Counter[str] = Counter()
        self.codec = codec
        self.commands: dict[int, float] = {}
        self.modes: dict[int, int] = {}
        self.last_command = initial_air
        self.deadline_misses = 0
        self.late_commands = 0
        self.rejected: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self.torque: list[float] = []
        self.air: list[float] = []

    @property
    def k(self) -> int:
        """The stroke index of the next segment to run."""
        return self.first_stroke + self.plant.k

    def has_command(self, k: int) -> bool:
        """The command for segment k is in."""
        return k in self.commands

    def on_message(self, msg: can.Message, t_ns: int = 0) -> Step:
        """Take ``ThrottleAirCommand`` frames; everything else is ignored."""
        frame = self.codec.decode(msg)
        if frame.name != ThrottleAirCommand.NAME:
            return _IDLE
        self.received[frame.name] += 1
        cmd = frame.value
        if not frame.ok or not isinstance(cmd, ThrottleAirCommand):
            self.rejected[frame.status.value] += 1
            return _IDLE
        target = unwrap(cmd.target_stroke, self.k)
        if target < self.k:
            self.late_commands += 1
            return _IDLE
        self.commands[target] = float(cmd.air_mg)
        self.modes[target] = cmd.mode
        return _IDLE

    def on_timer(self, t_ns: int) -> Step:
        """The plant's events are driven by its pacing loop, not by a timer."""
        return _IDLE

    def next_deadline_ns(self) -> int | None:
        """See :meth:`on_timer`."""
        return None

    def event(self) -> list[can.Message]:
        """Crank event: run segment k with its command (or hold) and report it."""
        k = self.k
        if k in self.commands:
            self.last_command = self.commands.pop(k)
        elif k > self.first_stroke:
            self.deadline_misses += 1
        for old in [t for t in self.commands if t < k]:
            del self.commands[old]
        for old in [t for t in self.modes if t < k]:
            del self.modes[old]
        sample = self.plant.step(self.last_command)
        self.last_torque = sample.torque
        if self.keep_series:
            self.torque.append(sample.torque)
            self.air.append(sample.air)
        f = self.faults
        frames = []
        for frame, drop, corrupt in (
            (EngineTorque(k, sample.torque, sample.cylinder), f.torque_drop, f.torque_corrupt),
            (EngineAir(k, sample.air, sample.rpm), f.air_drop, f.air_corrupt),
        ):
            name = frame.NAME
            msg = self.codec.pack(frame)
            if f.hits(drop, k):
                self.injected[f"{name}_dropped"] += 1
                continue
            if f.hits(corrupt, k):
                msg.data[4] ^= 0x01  # a payload bit flipped on the wire
                self.injected[f"{name}_corrupted"] += 1
            frames.append(msg)
            self.sent[name] += 1
        return frames

    def report(self) -> PlantReport:
        """Counts for the JSON report."""
        return PlantReport(
            strokes=self.plant.k,
            deadline_misses=self.deadline_misses,
            late_commands=self.late_commands,
            commands_rejected=dict(self.rejected),
            frames_sent=dict(self.sent),
            frames_received=dict(self.received),
            faults_injected=dict(self.injected),
        )
