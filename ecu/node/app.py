"""The ECU application: frames in, frames out; the time is passed in.

Receive path, never raising::

    can.Message ─► ReceivePipeline (codec.decode ─► FrameSupervisor ─► StrokeAssembler)
                ─► Health ─► ModeLadder ─► TorqueController.step(k, …)
                ─► [IgnitionCommand(k+δ)], ThrottleAirCommand(k+1), EcuStatus(k)

With the torque split (``spark.enabled``) the ignition command of the combustion k + δ
goes out first, every stroke; a matrix with no place for it (a user's) sends none, and the
engine then stays at base spark.

``on_message`` and ``on_timer`` return an :class:`~ecu.node.step.EcuStep`: the controller's
outputs and the frames to send, each with the receipt time of the last frame it needed, so
the runner can measure the latency up to the ``send`` call.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import can

from ecu.bus.codec import FrameCodec, UnknownNameError
from ecu.bus.frames import (
    UNTARGETED,
    EcuStatus,
    IgnitionCommand,
    ThrottleAirCommand,
    TorqueRequest,
)
from ecu.bus.matrix import MappedCodec
from ecu.config import Config
from ecu.control import ControllerOutput, Mode, TorqueController
from ecu.errors import ConfigError
from ecu.node.report import EcuReport
from ecu.node.step import IDLE, EcuStep, Outgoing
from ecu.supervision import FaultFlag, Health, ModeLadder, StrokeRecord, unwrap
from ecu.supervision.pipeline import ReceivePipeline

_FLAG_NAMES = tuple((f, f.name.lower()) for f in FaultFlag if f and f.name)


@dataclass
class ReferenceSchedule:
    """Torque requests by target stroke; the feed-forward asks for one stroke at a time.

    A request is clamped to ``[lo, hi]`` and to ``rate`` N·m per stroke from the nearest
    earlier one, so a corrupted or spoofed request can move the reference only that fast.
    """

    requests: dict[int, float] = field(default_factory=dict)
    latest_target: int | None = None
    missed: int = 0
    limited: int = 0
    lo: float = -math.inf
    hi: float = math.inf
    rate: float = math.inf

    def put(self, target: int, torque: float) -> None:
        """A request for stroke ``target`` (unwrapped)."""
        value = min(max(torque, self.lo), self.hi)
        before = [t for t in self.requests if t < target]
        if before:
            t0 = max(before)
            prev = self.requests[t0]
            step = self.rate * (target - t0)
            value = min(max(value, prev - step), prev + step)
        if value != torque:
            self.limited += 1
        self.requests[target] = value
        if self.latest_target is None or target > self.latest_target:
            self.latest_target = target

    def rebase(self, offset: int) -> None:
        """The stroke count jumped by ``offset``: requests keep their place relative to it."""
        self.requests = {t + offset: v for t, v in self.requests.items()}
        if self.latest_target is not None:
            self.latest_target += offset

    def get(self, target: int) -> tuple[float | None, bool]:
        """The request for ``target``, else the newest one before it (``exact`` False).

        Requests older than the newest one before ``target`` are dropped: they can never be
        needed again.
        """
        older = [t for t in self.requests if t < target]
        hold = max(older) if older else None
        for t in older:
            if t != hold:
                del self.requests[t]
        if target in self.requests:
            return self.requests[target], True
        if hold is not None:
            self.missed += 1
            return self.requests[hold], False
        return None, False


@dataclass
class StepLog:
    """Per-stroke outputs kept for the summary and the comparison with ``hil simulate``."""

    k: list[int] = field(default_factory=list)
    torque: list[float] = field(default_factory=list)
    reference: list[float] = field(default_factory=list)
    air_command: list[float] = field(default_factory=list)
    disturbance: list[float] = field(default_factory=list)
    mode: list[int] = field(default_factory=list)
    spark_efficiency: list[float] = field(default_factory=list)
    """η_sp decided at each stroke (for stroke k + δ); empty without the ignition path."""


class EcuApplication:
    """The ECU as a pure function of the frames it receives and the time it is told.

    Parameters
    ----------
    cfg : Config
        Validated configuration. ``observer.transport_delay`` must be 1 (on a bus the torque
        of stroke k is known at crank event k, so the command is for stroke k+1); anything
        else is refused with a :class:`~ecu.errors.ConfigError`.
    codec : FrameCodec, optional
        Shared codec (one is built from the DBC otherwise).
    keep_log : bool
        Keep per-stroke series (:attr:`log`).
    """

    def __init__(
        self,
        cfg: Config,
        codec: FrameCodec | MappedCodec | None = None,
        *,
        keep_log: bool = True,
    ) -> None:
        self.check_config(cfg)
        self.cfg = cfg
        self.codec: FrameCodec | MappedCodec = codec or FrameCodec()
        self.inputs = ReceivePipeline(cfg.ecu, self.codec)
        self.supervisor = self.inputs.supervisor
        self.assembler = self.inputs.assembler
        self.ladder = ModeLadder(cfg.ecu.ladder)
        self.controller = TorqueController.from_config(cfg)
        self.ignition = cfg.spark.enabled and self._has_ignition_frame(self.codec)
        e = cfg.ecu
        self.schedule = ReferenceSchedule(
            lo=e.request_min_nm, hi=e.request_max_nm, rate=e.request_rate_max_nm
        )
        self.requests_ignored = 0
        self.horizon = cfg.preview_horizon
        self.pair_timeout_ns = int(cfg.ecu.pair_timeout_ms * 1e6)
        self.initialised = False
        self.strokes = 0
        self.modes: Counter[str] = Counter()
        self.faults: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        self._torque_missing = 0
        self._last_k: int | None = None
        self._last_reference: float | None = None
        self.last_output: ControllerOutput | None = None
        self.keep_log = keep_log
        self.log = StepLog()

    @staticmethod
    def check_config(cfg: Config) -> None:
        """Refuse what the ECU on a bus cannot do (a one-line :class:`ConfigError`)."""
        if cfg.observer.transport_delay != 1:
            raise ConfigError(
                f"observer.transport_delay = {cfg.observer.transport_delay}: on a bus the "
                "torque of stroke k is known at crank event k, so the ECU can only command "
                "stroke k+1 (observer.transport_delay must be 1)"
            )

    @staticmethod
    def _has_ignition_frame(codec: FrameCodec | MappedCodec) -> bool:
        """The matrix has a place for the ignition command (a user's may not)."""
        try:
            codec.frame_id(IgnitionCommand)
        except UnknownNameError:
            return False
        return True

    @property
    def received(self) -> Counter[str]:
        """Frames received, by message name (unknown ids by their hex id)."""
        return self.inputs.received

    # -- inputs -----------------------------------------------------------------------
    def on_message(self, msg: can.Message, t_ns: int) -> EcuStep:
        """Handle one frame received at ``t_ns`` (ns, the runner's clock)."""
        got = self.inputs.push(msg, t_ns)
        if got.request is not None:
            self._on_request(got.request)
            return IDLE
        if not got.records:
            return IDLE
        return self._process(got.records)

    def on_timer(self, t_ns: int) -> EcuStep:
        """Process a stroke whose partner frame is overdue (wall-time pairing deadline)."""
        t0 = self.inputs.oldest_open_t_ns()
        if t0 is None or t_ns - t0 < self.pair_timeout_ns:
            return IDLE
        return self._process(self.inputs.flush())

    def next_deadline_ns(self) -> int | None:
        """When :meth:`on_timer` next has work, in the runner's clock (ns)."""
        t0 = self.inputs.oldest_open_t_ns()
        return None if t0 is None else t0 + self.pair_timeout_ns

    def _on_request(self, req: TorqueRequest) -> None:
        if self.supervisor.spoof_suspected(TorqueRequest.NAME):
            self.requests_ignored += 1  # a second sender: hold the last trusted requests
            return
        ref = self.assembler.next_stroke
        raw = req.target_stroke
        if raw == UNTARGETED:  # a user's matrix without a target: for what is needed next
            target = (ref if ref is not None else 0) + self.horizon
        else:
            target = unwrap(raw, ref) if ref is not None else raw
        self.schedule.put(target, req.torque_nm)

    # -- one stroke ---------------------------------------------------------------------
    def _process(self, records: list[StrokeRecord]) -> EcuStep:
        frames: list[Outgoing] = []
        outputs: list[ControllerOutput] = []
        for rec in records:
            result = self._stroke(rec)
            if result is not None:
                outputs.append(result[0])
                frames += result[1]
        return EcuStep(tuple(frames), tuple(outputs)) if outputs else IDLE

    def _stroke(self, rec: StrokeRecord) -> tuple[ControllerOutput, list[Outgoing]] | None:
        k = rec.k
        last = self._last_k
        self._last_k = k
        if last is not None and k - last > self.assembler.max_gap:
            # The engine's stroke count jumped (a plant or sensor restart): the clocks of
            # the timeouts and the requests move with it, instead of seeing every frame as
            # ages old.
            self.supervisor.rebase(k - last - 1)
            self.schedule.rebase(k - last - 1)
        faults = self.supervisor.tick(k)
        torque_ok = rec.torque is not None and math.isfinite(rec.torque)
        self._torque_missing = 0 if torque_ok else self._torque_missing + 1
        reference, exact = self.schedule.get(k + self.horizon)
        if reference is None:
            # No request yet: hold the torque the engine makes (or the last reference).
            reference = self._last_reference if self._last_reference is not None else rec.torque
        if reference is None:
            return None  # nothing known at all yet: no command to make
        self._last_reference = reference
        health = Health(
            k=k,
            torque_valid=torque_ok,
            air_valid=rec.air is not None,
            request_valid=exact,
            torque_missing_strokes=self._torque_missing,
            request_age=self.supervisor.age(TorqueRequest.NAME, k),
            faults=faults,
            spoof_suspected=self.supervisor.spoof_suspected(),
        )
        if not self.initialised:
            if not torque_ok:
                return None
            # Start bumpless from the operating point the engine is in (with the nominal
            # air for its torque if the first stroke's air frame is missing).
            assert rec.torque is not None
            self.controller.reset(rec.torque, rec.air)
            self.initialised = True
        requested = self.ladder.update(health)
        result = self.controller.step(k, rec.torque, reference, air=rec.air, mode=requested)
        mode = result.mode  # what the controller applied (e.g. no observer when disabled)
        self.last_output = result
        self.strokes += 1
        self.modes[mode.name] += 1
        if faults:
            for flag, name in _FLAG_NAMES:
                if flag in faults:
                    self.faults[name] += 1
        if health.spoof_suspected:
            self.faults["spoof_suspected"] += 1
        if self.keep_log:
            lg = self.log
            lg.k.append(k)
            lg.torque.append(rec.torque if rec.torque is not None else math.nan)
            lg.reference.append(reference)
            lg.air_command.append(result.air_command)
            lg.disturbance.append(result.disturbance)
            lg.mode.append(int(mode))
            if self.controller.spark is not None:
                lg.spark_efficiency.append(result.spark_efficiency)
        t_ref = rec.t_ns if rec.t_ns is not None else 0
        sent = []
        if self.ignition:
            # First: the combustion it is for comes before the segment the air is for.
            ignition = self.codec.pack(
                IgnitionCommand(result.spark_stroke, result.spark_efficiency, int(mode))
            )
            if ignition is not None:
                sent.append(Outgoing(ignition, t_ref))
                self.sent[IgnitionCommand.NAME] += 1
        command = self.codec.pack(
            ThrottleAirCommand(result.target_stroke, result.air_command, int(mode))
        )
        status = self.codec.pack(
            EcuStatus(k, max(-1000.0, min(1000.0, result.disturbance)), int(faults), int(mode))
        )
        for msg, name in ((command, ThrottleAirCommand.NAME), (status, EcuStatus.NAME)):
            if msg is not None:  # a user's matrix may have no place for the status
                sent.append(Outgoing(msg, t_ref))
                self.sent[name] += 1
        return result, sent

    # -- reporting ---------------------------------------------------------------------
    def report(self) -> EcuReport:
        """Counts for the JSON report."""
        return EcuReport(
            strokes=self.strokes,
            modes={m.name: self.modes.get(m.name, 0) for m in Mode},
            # NONE: the ECU never commanded (no stroke with a valid torque yet)
            final_mode=self.controller.mode.name if self.strokes else "NONE",
            faults=dict(self.faults),
            frames_received=dict(self.received),
            frames_sent=dict(self.sent),
            supervision=self.supervisor.stats(),
            assembly=self.assembler.stats.as_dict(),
            requests_missed=self.schedule.missed,
            requests_limited=self.schedule.limited,
            requests_ignored=self.requests_ignored,
        )
