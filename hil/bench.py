"""``hil bench``: plant, TCU and ECU on one bus.

On python-can's ``virtual`` interface the three run in this process, stepped in a fixed
order (deterministic, lockstep or paced in real time). On any other interface (SocketCAN
``vcan0``, a real CAN adapter) they run as three processes — ``hil plant``, ``hil tcu`` and
``ecu run`` — and the bench gathers their reports.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np
from numpy.typing import NDArray

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import (
    EngineAir,
    EngineTorque,
    IgnitionCommand,
    ThrottleAirCommand,
    TorqueRequest,
    signal,
)
from ecu.config import dump_toml
from ecu.control import ControllerOutput, Mode
from ecu.errors import ConfigError, EcuDobError
from ecu.model import stroke_period_s
from ecu.node import EcuApplication, NodeStats
from ecu.node.bus import open_node_bus as open_bus
from ecu.node.bus import resolve_bus
from ecu.node.process import stop_with_parent
from ecu.node.recorder import FrameRecorder
from ecu.node.report import EcuReport, LatencySummary
from ecu.node.runner import send_all
from ecu.node.step import EcuStep, Outgoing, Step
from ecu.report import Report, optional
from hil.config import HilConfig
from hil.faults import FaultInjector, FaultSpec, InjectingBus
from hil.nodes import PlantApplication, TcuApplication
from hil.nodes.pacing import run_events
from hil.nodes.plant import PlantReport
from hil.nodes.tcu import TcuReport
from hil.scenarios import reference_profile
from hil.simulate import (
    make_plant,
    quantization_bound,
    simulate,
    spark_figures,
    tracking_metrics,
)

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

Array = NDArray[np.float64]

LOG_EPOCH_S = 1_700_000_000.0
"""Time of crank event 0 in a lockstep log, s since 1970 (2023-11-14 22:13:20 UTC)."""


@dataclass
class FaultSummary(Report):
    """The ``faults`` object of the bench report: the ECU's fault-flag counts (strokes with
    each flag, as before), and with ``--fault`` what was injected and what was detected,
    per kind."""

    flags: dict[str, int] = field(default_factory=dict)
    injected: dict[str, int] = field(default_factory=dict)
    detected: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The flag counts at the top level (the keys of before), then ``injected`` and
        ``detected``."""
        return {**self.flags, "injected": dict(self.injected), "detected": dict(self.detected)}


@dataclass
class BenchReport(Report):
    """``hil bench --json``: the keys of DESIGN §5, in this order.

    Errors and the reference are in N·m, latencies in µs, counts in strokes or frames. The
    comparison with ``hil simulate`` (the last five fields) is there when the run is longer
    than ``scenario.settle_strokes``.
    """

    scenario: str
    interface: str
    pacing: str
    rms_error: float
    peak_error: float
    strokes: int
    strokes_per_s: float | None
    latency: LatencySummary
    deadline_misses: int
    late_commands: int
    faults_injected: dict[str, int]
    modes: dict[str, int]
    final_mode: str
    faults: FaultSummary
    frames_sent: dict[str, int]
    frames_received: dict[str, dict[str, int]]
    supervision: dict[str, dict[str, int]]
    assembly: dict[str, int]
    requests_missed: int
    receive_buffer_bytes: int | None
    processes: dict[str, int]
    commands_out_of_limits: int = 0
    unhandled_exceptions: int = 0
    recovery_strokes: dict[str, int] = field(default_factory=dict)
    worst_command_step_mg: float = 0.0
    worst_command_step_in_faults_mg: dict[str, float] = field(default_factory=dict)
    units: dict[str, str] = field(
        default_factory=lambda: {
            "torque": "N·m", "air": "mg/stroke", "latency": "µs", "strokes_per_s": "1/s",
            "counts": "strokes or frames",
        }
    )  # fmt: skip
    rms_error_feedforward_only: float | None = optional()
    simulate_rms_error: float | None = optional()
    max_deviation_from_simulate: float | None = optional()
    deviation_bound: float | None = optional()
    deviation_bound_valid: bool | None = optional()
    rms_error_air_only: float | None = optional()
    peak_error_air_only: float | None = optional()
    fuel_penalty_percent: float | None = optional()
    spark_limited_strokes: int | None = optional()


@dataclass
class BenchRun:
    """What a bench run produced: the report and the series behind it (index = stroke)."""

    report: BenchReport
    reference: Array
    torque: Array
    simulate_torque: Array | None
    air_command: Array | None = None
    disturbance: Array | None = None
    mode: NDArray[np.int_] | None = None
    nodes: dict[str, Report] = field(default_factory=dict)
    mode_by_stroke: dict[int, int] = field(default_factory=dict)
    spark_efficiency: Array | None = None
    """η_sp the plant applied to each segment's combustion (with the ignition path)."""

    @property
    def metrics(self) -> dict[str, object]:
        """The report as JSON (what ``--json`` writes)."""
        return self.report.to_json()

    def to_dataframe(self) -> pd.DataFrame:
        """One row per stroke: request and torque (N·m), the offline simulation's torque,
        and — when the ECU ran in this process — its command, estimate (mg) and mode."""
        import pandas as pd

        n = len(self.torque)
        cols: dict[str, Any] = {"k": np.arange(n), "reference_nm": self.reference[:n],
                                "torque_nm": self.torque}  # fmt: skip
        if self.simulate_torque is not None:
            cols["simulate_torque_nm"] = self.simulate_torque[:n]
        named = (
            ("air_command_mg", self.air_command),
            ("disturbance_mg", self.disturbance),
            ("mode", self.mode),
        )
        for name, series in named:
            if series is not None and len(series) == n:
                cols[name] = series
        return pd.DataFrame(cols)

    def plot(self) -> Figure:
        """The figure of ``hil bench --plot``."""
        from hil.plots import plot_bench

        return plot_bench(self)


class BenchError(EcuDobError):
    """The bench could not run (a node failed to start or to report)."""


def check_bench_config(cfg: HilConfig) -> None:
    """Refuse what a bus cannot do: the ECU's own rules (:meth:`EcuApplication.check_config`)."""
    EcuApplication.check_config(cfg)


def _ignore(msg: can.Message) -> None:
    return None


def _drain(bus: can.BusABC, handle: Callable[[can.Message], object]) -> int:
    n = 0
    while (msg := bus.recv(timeout=0.0)) is not None:
        handle(msg)
        n += 1
    return n


class _FaultBook:
    """What the bench counts about the faults it injects: the commands the ECU made (for
    the limits), the modes (for recovery), exceptions that escaped a node. Recovery and the
    worst steps are kept as running figures, so a soak of 10⁶ strokes needs no series; with
    ``keep`` the mode and step of every stroke are kept too (for the fault table)."""

    def __init__(self, cfg: HilConfig, faults: Sequence[FaultSpec], *, keep: bool) -> None:
        a = cfg.actuator
        self.lo, self.hi, self.rate = a.air_min_mg, a.air_max_mg, a.rate_max_mg
        self.out_of_limits = 0
        self.exceptions = 0
        self.worst_step = 0.0
        self._last: float | None = None
        self.keep = keep
        self.modes: dict[int, int] = {}
        self.faults = tuple(faults)
        self.recovery = [0] * len(self.faults)
        self._recovered = [False] * len(self.faults)
        self._run = [0] * len(self.faults)
        self.worst_in = [0.0] * len(self.faults)

    def commands(self, outputs: tuple[ControllerOutput, ...], k: int) -> None:
        """The ECU's outputs at the plant's stroke ``k`` (the clock of the fault windows)."""
        active = Mode.OBSERVER_ACTIVE
        for out in outputs:
            u, mode = out.air_command, out.mode
            step = abs(u - self._last) if self._last is not None else 0.0
            self.worst_step = max(self.worst_step, step)
            bad = not (self.lo - 1e-9 <= u <= self.hi + 1e-9) or step > self.rate + 1e-9
            self.out_of_limits += bad
            self._last = u
            if self.keep:
                self.modes[k] = int(mode)
            for i, f in enumerate(self.faults):
                if f.rate is not None:  # the longest run out of observer mode
                    self._run[i] = 0 if mode is active else self._run[i] + 1
                    self.recovery[i] = max(self.recovery[i], self._run[i])
                    self.worst_in[i] = max(self.worst_in[i], step)
                    continue
                if k < f.start or self._recovered[i]:
                    continue
                self.worst_in[i] = max(self.worst_in[i], step)
                if k >= f.end and mode is active:
                    self._recovered[i] = True
                    self.recovery[i] = k - f.end

    def close(self, strokes: int) -> None:
        """Faults whose recovery the run did not see end count to the end of the run."""
        for i, f in enumerate(self.faults):
            if f.rate is None and not self._recovered[i] and f.end < strokes:
                self.recovery[i] = strokes - f.end

    def per_kind(self, values: Sequence[float]) -> dict[str, float]:
        out: dict[str, float] = {}
        for f, v in zip(self.faults, values, strict=True):
            out[f.kind] = max(out.get(f.kind, 0.0), v)
        return out


def run_in_process(
    cfg: HilConfig,
    strokes: int,
    log: str | Path | None = None,
    *,
    faults: Sequence[FaultSpec] = (),
    seed: int = 0,
    series: bool = True,
) -> BenchRun:
    """The three nodes on a python-can ``virtual`` bus, in this process.

    ``series=False`` keeps no per-stroke series (tracking errors, recovery and worst steps
    as running figures, no offline simulation): memory stays flat over a soak of 10⁶ strokes.

    ``lockstep`` runs on virtual time: crank event k is at k·T (T the stroke period at
    ``plant.rpm``), every frame of an event is received at that time, and the ECU's pairing
    deadline is a point on the same clock, reached when the bus has nothing more to deliver.
    The run is therefore the same on any machine; only the latency figures (wall time from
    the frame that completed a stroke to the command's ``send``) measure the machine.
    ``realtime`` runs on the wall clock, events every T.

    ``faults`` (``--fault``) act between the nodes: each sender's frames go through one
    :class:`~hil.faults.FaultInjector` (seeded by ``seed``), which also adds the frames of
    an attacker, a babbling node or a flood; the node faults restart the plant's stroke
    count, stop and restart the ECU (warm: it starts again from the engine's operating
    point), or silence the TCU. Every call into a node is guarded: an exception that
    escaped one would be counted (``unhandled_exceptions``), not end the run.
    """
    check_bench_config(cfg)
    reference = reference_profile(cfg.scenario, strokes)
    plant = make_plant(cfg)
    u0 = plant.steady_air_for_torque(float(reference[0]))
    plant.reset_steady(u0)
    plant_app = PlantApplication(plant, u0, FrameCodec(), cfg.faults, keep_series=series)
    ecu_app = EcuApplication(cfg, FrameCodec(), keep_log=series)
    retired: list[EcuReport] = []  # the ECUs before an ecu-restart
    tcu_app = TcuApplication(reference, cfg.preview_horizon, cfg.tcu.lead_strokes, FrameCodec())
    command_id = ecu_app.codec.frame_id(ThrottleAirCommand)
    injector = FaultInjector(
        faults, FrameCodec(), seed=seed, lead=cfg.tcu.lead_strokes + cfg.preview_horizon
    )
    book = _FaultBook(cfg, faults, keep=series)
    track = _Tracking(min(cfg.scenario.settle_strokes, max(0, strokes - 1)))
    cur = {"k": 0, "ecu_down": 0}

    raw: dict[str, can.BusABC] = {}  # opened inside the try below, shut down by its finally
    buses: dict[str, can.BusABC] = {}
    ecu_stats = NodeStats()
    other = NodeStats()
    ok = False
    realtime = cfg.plant.pacing == "realtime"
    period = stroke_period_s(cfg.plant.rpm, cfg.plant.cylinders)
    period_ns = round(period * 1e9)
    clock = {"t_ns": 0}  # virtual time in lockstep

    def now_ns() -> int:
        return time.perf_counter_ns() if realtime else clock["t_ns"]

    def guarded(call: Callable[[], Step]) -> Step:
        try:
            return call()
        except Exception:  # a node's promise is that nothing escapes; count it if it does
            book.exceptions += 1
            return Step()

    def ecu_sends(step: Step, t_wall: int) -> None:
        if isinstance(step, EcuStep):
            book.commands(step.outputs, cur["k"])
        if step.frames:
            # Latency is wall time from this frame's receipt to the send.
            send_all(buses["ecu"], [Outgoing(o.msg, t_wall) for o in step.frames], ecu_stats,
                     measured_id=command_id)  # fmt: skip

    def to_ecu(m: can.Message) -> None:
        if cur["ecu_down"]:
            return  # the ECU process is not running: its socket is closed
        t_wall = time.perf_counter_ns()
        ecu_sends(guarded(lambda: ecu_app.on_message(m, now_ns())), t_wall)

    def ecu_timer(t_ns: int) -> None:
        if cur["ecu_down"]:
            return
        t_wall = time.perf_counter_ns()
        ecu_sends(guarded(lambda: ecu_app.on_timer(t_ns)), t_wall)

    def to_tcu(m: can.Message) -> None:
        send_all(buses["tcu"], guarded(lambda: tcu_app.on_message(m)).frames, other)

    def to_plant(m: can.Message) -> None:
        guarded(lambda: plant_app.on_message(m))

    def pump() -> int:
        n = _drain(buses["tcu"], to_tcu)
        n += _drain(buses["ecu"], to_ecu)
        if realtime:
            ecu_timer(time.perf_counter_ns())
        n += _drain(buses["plant"], to_plant)
        n += _drain(buses["log"], record)
        _drain(raw["wire"], _ignore)  # the attacker's bus hears everyone: it keeps nothing
        return n

    def record(m: can.Message) -> None:
        if not realtime:
            # Lockstep logs carry the engine's stroke timing (virtual time from a fixed
            # epoch), so a player replays them at the real rate and reruns write the same file.
            m.timestamp = LOG_EPOCH_S + clock["t_ns"] / 1e9
        recorder(m)

    def serve(until: float, done: Callable[[], bool]) -> None:
        if realtime:
            while not done() and (now := time.perf_counter()) < until:
                if pump() == 0:
                    time.sleep(min(0.0005, until - now))
            return
        # Lockstep on virtual time: deliver until the bus is quiet; then the ECU's pairing
        # deadline, if it has one before the next crank event, is the next thing to happen.
        horizon = clock["t_ns"] + period_ns
        while not done():
            if pump():
                continue
            deadline = None if cur["ecu_down"] else ecu_app.next_deadline_ns()
            if deadline is None or deadline >= horizon:
                return  # nothing can bring the command now: the plant will hold (a miss)
            clock["t_ns"] = max(clock["t_ns"], deadline)
            ecu_timer(clock["t_ns"])

    def node_faults(k: int) -> None:
        nonlocal ecu_app
        jump = injector.node_fault("plant-restart", k)
        if jump is not None:
            plant_app.first_stroke += jump.arg  # the plant restarts: its index jumps
        down = injector.node_fault("ecu-restart", k)
        if down is not None and not cur["ecu_down"]:
            retired.append(ecu_app.report())
            cur["ecu_down"] = 1
        elif down is None and cur["ecu_down"]:
            # The ECU process starts again: a fresh application, which starts bumpless from
            # the engine's operating point at the first stroke with a valid torque.
            ecu_app = EcuApplication(cfg, FrameCodec(), keep_log=series)
            cur["ecu_down"] = 0

    def event() -> None:
        k = plant_app.plant.k
        cur["k"] = k
        if not realtime:
            clock["t_ns"] = k * period_ns
        if faults:
            node_faults(k)
        for frame in plant_app.event():
            buses["plant"].send(frame)
        track.add(k, plant_app.last_torque - float(reference[k]))
        if faults:
            for extra in injector.due(k):
                raw["wire"].send(extra)
        pump()

    recorder = FrameRecorder(log)  # its temporary file: removed by the finally below
    try:
        for name in ("plant", "ecu", "tcu", "log", "wire"):
            raw[name] = open_bus(cfg)
        for name in ("plant", "ecu", "tcu"):
            buses[name] = (
                InjectingBus(raw[name], injector, lambda: cur["k"]) if faults else raw[name]
            )
        buses["log"] = raw["log"]
        send_all(buses["tcu"], tcu_app.prefill().frames, other)
        elapsed = run_events(
            strokes,
            pacing=cfg.plant.pacing,
            period_s=period,
            command_timeout_s=cfg.plant.command_timeout_ms / 1000.0,
            event=event,
            serve=serve,
            has_command=plant_app.has_command,
        )
        pump()
        ok = True
    finally:
        recorder.close(ok)
        for name, bus in raw.items():  # a wrapper's bus is shut down through the wrapper
            wrapper = buses.get(name)
            (wrapper if wrapper is not None else bus).shutdown()

    ecu_report = ecu_app.report()
    for old in retired:
        ecu_report = ecu_report.merged(old)
    ecu_report.latency = ecu_stats.latency_summary()
    plant_report = plant_app.report()
    book.close(strokes)
    run = _report(
        cfg,
        reference,
        plant_app.torque if series else None,
        ecu_report,
        plant_report,
        tcu_app.report(),
        elapsed,
        {"bench": os.getpid()},
        tracking=track,
        strokes=plant_app.plant.k,
    )
    rep = run.report
    rep.commands_out_of_limits = book.out_of_limits
    rep.unhandled_exceptions = book.exceptions
    rep.worst_command_step_mg = book.worst_step
    if faults:
        rep.faults.injected = dict(injector.injected)
        rep.faults.detected = detected(faults, ecu_report, rep, plant_report)
        rep.recovery_strokes = {k: int(v) for k, v in book.per_kind(book.recovery).items()}
        rep.worst_command_step_in_faults_mg = book.per_kind(book.worst_in)
    lg = ecu_app.log
    if series:
        run.air_command = np.asarray(lg.air_command)
        run.disturbance = np.asarray(lg.disturbance)
        run.mode = np.asarray(lg.mode)
    run.mode_by_stroke = book.modes
    return run


class _Tracking:
    """Running rms and peak of torque − reference after ``settle`` strokes, N·m."""

    def __init__(self, settle: int) -> None:
        self.settle = settle
        self.n = 0
        self.sum_sq = 0.0
        self.peak = 0.0

    def add(self, k: int, error: float) -> None:
        if k >= self.settle:
            self.n += 1
            self.sum_sq += error * error
            self.peak = max(self.peak, abs(error))

    def figures(self) -> dict[str, float]:
        if self.n == 0:
            raise ConfigError(
                f"scenario.settle_strokes = {self.settle} leaves no strokes to evaluate: "
                "run more strokes"
            )
        return {"rms_error": (self.sum_sq / self.n) ** 0.5, "peak_error": self.peak}


def detected(
    faults: Sequence[FaultSpec], ecu: EcuReport, bench: BenchReport, plant: PlantReport
) -> dict[str, int]:
    """Per fault kind, the count of the evidence the receivers saw of it (their own
    counters, never the injector's): e.g. CRC errors for ``corrupt-crc``, timeouts for
    ``silence``, deadline misses for a dropped command."""
    out: dict[str, int] = {}
    for f in faults:
        sup = ecu.supervision.get(TorqueRequest.NAME if f.kind == "tcu-silent" else f.frame, {})
        asm = ecu.assembly

        def s(*keys: str, _sup: dict[str, int] = sup) -> int:
            return sum(int(_sup.get(key, 0)) for key in keys)

        if f.frame == IgnitionCommand.NAME:  # the plant receives: missing means no retard
            n = (plant.ignition_missing or 0) + sum((plant.ignition_rejected or {}).values())
        elif f.frame == ThrottleAirCommand.NAME:  # the plant is the receiver
            n = bench.deadline_misses + bench.late_commands
            n += sum(plant.commands_rejected.values())
        elif f.kind in ("drop", "silence", "tcu-silent"):
            n = s("lost", "timeouts") + asm.get("missing", 0) + asm.get("incomplete", 0)
        elif f.kind in ("duplicate", "freeze-counter"):
            n = s("repeated")
        elif f.kind in ("delay", "reorder"):
            n = s("out_of_sequence", "lost") + asm.get("late", 0) + asm.get("out_of_order", 0)
        elif f.kind == "corrupt-crc":
            n = s("crc_errors")
        elif f.kind == "skip-counter":
            n = s("out_of_sequence", "lost")
        elif f.kind == "out-of-range":
            n = s("out_of_range")
        elif f.kind == "babble":
            n = s("crc_errors", "invalid_counter", "bad_length")
        elif f.kind == "spoof":
            n = ecu.faults.get("spoof_suspected", 0)
        elif f.kind == "flood":
            n = sum(v for k, v in ecu.frames_received.items() if k.startswith("0x"))
        elif f.kind == "plant-restart":
            n = asm.get("resyncs", 0)
        else:  # ecu-restart: the plant sees the commands stop
            n = bench.deadline_misses
        out[f.kind] = out.get(f.kind, 0) + n
    return out


def _report(
    cfg: HilConfig,
    reference: Array,
    torque: list[float] | None,
    ecu: EcuReport,
    plant: PlantReport,
    tcu: TcuReport,
    elapsed: float,
    processes: dict[str, int],
    *,
    tracking: _Tracking | None = None,
    strokes: int | None = None,
) -> BenchRun:
    if torque is not None:
        strokes = len(torque)
        y = np.asarray(torque, dtype=float)
    else:
        assert strokes is not None and tracking is not None
        y = np.zeros(0)
    r = reference[:strokes]
    settle = min(cfg.scenario.settle_strokes, max(0, strokes - 1))
    if torque is not None or tracking is None:
        m = tracking_metrics(r, y, settle)
    else:
        m = tracking.figures()
    offline = (
        simulate(cfg, strokes)
        if torque is not None and strokes > cfg.scenario.settle_strokes
        else None
    )
    report = BenchReport(
        scenario=cfg.scenario.kind,
        interface=cfg.bus.interface,
        pacing=cfg.plant.pacing,
        rms_error=m["rms_error"],
        peak_error=m["peak_error"],
        strokes=strokes,
        strokes_per_s=strokes / elapsed if elapsed > 0 else None,
        latency=ecu.latency or LatencySummary(),
        deadline_misses=plant.deadline_misses,
        late_commands=plant.late_commands,
        faults_injected=plant.faults_injected,
        modes=ecu.modes,
        final_mode=ecu.final_mode,
        faults=FaultSummary(flags=ecu.faults),
        frames_sent=_merge(ecu.frames_sent, plant.frames_sent, tcu.frames_sent),
        frames_received={"ecu": ecu.frames_received, "plant": plant.frames_received},
        supervision=ecu.supervision,
        assembly=ecu.assembly,
        requests_missed=ecu.requests_missed,
        receive_buffer_bytes=ecu.receive_buffer_bytes,
        processes=processes,
    )
    if cfg.nominal.Hu == 1.0:
        report.units["torque"] = "normalised"  # the paper's units (H_u = 1)
    sim = None
    if offline is not None:
        sim = offline.with_observer.torque[:strokes]
        om = offline.report
        report.rms_error_feedforward_only = om.rms_error_feedforward_only
        report.simulate_rms_error = om.rms_error
        report.max_deviation_from_simulate = float(np.max(np.abs(y[settle:] - sim[settle:])))
        report.deviation_bound = quantization_bound(cfg, r, _resolutions())
        # The bound holds for the linear, undisturbed loop only: no actuator limit reached,
        # nothing lost on the bus, the observer active throughout.
        report.deviation_bound_valid = (
            om.limited_strokes == 0
            and not plant.faults_injected
            and ecu.modes.get("OBSERVER_ACTIVE", 0) == strokes
            and ecu.requests_missed == 0
            and plant.deadline_misses == 0
            and not cfg.spark.enabled  # η_sp = r/T̂_air is not linear
        )
        if cfg.spark.enabled:
            report.rms_error_air_only = om.rms_error_air_only
            report.peak_error_air_only = om.peak_error_air_only
    eta = None
    if cfg.spark.enabled and plant.spark_efficiency is not None and torque is not None:
        eta = np.asarray(plant.spark_efficiency[:strokes], dtype=float)
        # η_sp,min within half a step of the DBC's SparkEfficiency resolution
        res = FrameCodec().resolution(IgnitionCommand.NAME, signal(IgnitionCommand, "efficiency"))
        sp = spark_figures(y, eta, settle, cfg.spark.efficiency_min, tol=res / 2)
        report.fuel_penalty_percent = sp["fuel_penalty_percent"]
        report.spark_limited_strokes = int(sp["spark_limited_strokes"])
    nodes: dict[str, Report] = {"ecu": ecu, "plant": plant, "tcu": tcu}
    return BenchRun(report, r, y, sim, nodes=nodes, spark_efficiency=eta)


def _resolutions() -> dict[str, float]:
    """The CAN resolution at each point the bus quantises, from the DBC."""
    c = FrameCodec()
    return {
        "torque": c.resolution(EngineTorque.NAME, signal(EngineTorque, "torque_nm")),
        "air": c.resolution(EngineAir.NAME, signal(EngineAir, "air_mg")),
        "command": c.resolution(ThrottleAirCommand.NAME, signal(ThrottleAirCommand, "air_mg")),
        "reference": c.resolution(TorqueRequest.NAME, signal(TorqueRequest, "torque_nm")),
    }


def _merge(*counts: dict[str, int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in counts:
        for k, v in c.items():
            out[k] = out.get(k, 0) + v
    return out


# -- separate processes -------------------------------------------------------------------------


def _spawn(argv: list[str], env: dict[str, str], stderr: Path) -> subprocess.Popen[str]:
    # stderr goes to a file: a pipe nobody reads while the node runs could fill and block it.
    with stderr.open("w") as err:
        return subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=env,
            preexec_fn=stop_with_parent,  # orphans are stopped by the kernel
        )


def _last_line(path: Path) -> str:
    lines = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    return lines[-1] if lines else "(no message)"


def _wait_ready(proc: subprocess.Popen[str], name: str, timeout_s: float, stderr: Path) -> None:
    """Wait for the node's ``ready`` line, at most ``timeout_s``."""
    assert proc.stdout is not None
    t_end = time.monotonic() + timeout_s
    while (left := t_end - time.monotonic()) > 0:
        readable, _, _ = select.select([proc.stdout], [], [], left)
        if not readable:
            break
        line = proc.stdout.readline()
        if line.strip() == "ready":
            return
        if not line:  # EOF: the node has exited
            proc.wait()
            raise BenchError(f"{name} exited before it was ready: {_last_line(stderr)}")
    raise BenchError(f"{name} was not ready within {timeout_s:.0f} s")


def run_processes(
    cfg: HilConfig,
    strokes: int,
    log: str | Path | None = None,
    *,
    faults: Sequence[FaultSpec] = (),
    seed: int = 0,
    start_timeout_s: float = 120.0,
) -> BenchRun:
    """ECU, TCU and plant as three processes on ``cfg.bus``; this process records the log.

    ``faults`` go to the node that sends the frame (the plant also applies the command's
    faults, on the wire between ECU and plant, and sends the attacker's, babbling and flood
    frames); ``ecu-restart`` needs the ECU in this process and is refused here.
    """
    if any(f.kind == "ecu-restart" for f in faults):
        raise ConfigError(
            "--fault ecu-restart runs in the in-process bench (bus.interface = virtual)"
        )
    to_tcu = [f.text for f in faults if f.frame == TorqueRequest.NAME or f.kind == "tcu-silent"]
    to_plant = [f.text for f in faults if f.text not in to_tcu]
    fault_args = {
        "plant": [a for t in to_plant for a in ("--fault", t)] + ["--seed", str(seed)],
        "tcu": [a for t in to_tcu for a in ("--fault", t)] + ["--seed", str(seed)],
    }
    check_bench_config(cfg)
    reference = reference_profile(cfg.scenario, strokes)
    with tempfile.TemporaryDirectory(prefix="ecu-dob-bench-") as tmpdir:
        tmp = Path(tmpdir)
        # Each node is given what it owns: the ECU its own sections, the world all of them.
        cfg_path = tmp / "config.toml"
        cfg_path.write_text(dump_toml(cfg), encoding="utf-8")
        ecu_cfg_path = tmp / "ecu.toml"
        ecu_cfg_path.write_text(dump_toml(cfg.ecu_only()), encoding="utf-8")
        bindir = Path(sys.executable).parent
        common = ["--config", str(cfg_path), "--strokes", str(strokes)]
        ecu_common = ["--config", str(ecu_cfg_path), "--strokes", str(strokes)]
        env = dict(os.environ)
        # A safety net only (the nodes stop after --strokes): generous, because a Python
        # process can take many seconds to start on a slow machine (the test VM: ~7 s),
        # and the bus is quiet between the TCU's first requests and the plant's start.
        idle = ["--idle-timeout", str(max(120.0, 4 * cfg.plant.command_timeout_ms / 1000.0))]
        procs: dict[str, subprocess.Popen[str]] = {}
        ok = False
        log_bus: can.BusABC | None = None
        recorder = FrameRecorder(log)
        try:
            log_bus = open_bus(cfg) if log else None
            err = {name: tmp / f"{name}.err" for name in ("ecu", "tcu", "plant")}
            procs["ecu"] = _spawn(
                [str(bindir / "ecu"), "run", *ecu_common, *idle, "--json", str(tmp / "ecu.json")],
                env,
                err["ecu"],
            )
            # One at a time: the TCU's first requests must find the ECU listening.
            _wait_ready(procs["ecu"], "ecu", start_timeout_s, err["ecu"])
            procs["tcu"] = _spawn(
                [
                    str(bindir / "hil"),
                    "tcu",
                    *common,
                    *idle,
                    *fault_args["tcu"],
                    "--json",
                    str(tmp / "tcu.json"),
                ],
                env,
                err["tcu"],
            )
            _wait_ready(procs["tcu"], "tcu", start_timeout_s, err["tcu"])
            procs["plant"] = _spawn(
                [
                    str(bindir / "hil"),
                    "plant",
                    *common,
                    *fault_args["plant"],
                    "--json",
                    str(tmp / "plant.json"),
                    "--torque-out",
                    str(tmp / "torque.npy"),
                ],
                env,
                err["plant"],
            )
            _wait_ready(procs["plant"], "plant", start_timeout_s, err["plant"])
            while procs["plant"].poll() is None:
                if log_bus is not None:
                    msg = log_bus.recv(timeout=0.05)
                    if msg is not None:
                        recorder(msg)
                else:
                    time.sleep(0.05)
            for name in ("ecu", "tcu"):
                try:
                    procs[name].wait(timeout=30.0)
                except subprocess.TimeoutExpired:
                    procs[name].terminate()
                    procs[name].wait(timeout=10.0)
            if log_bus is not None:
                while (msg := log_bus.recv(timeout=0.2)) is not None:
                    recorder(msg)
            reports: dict[str, dict[str, object]] = {}
            for name, proc in procs.items():
                if proc.returncode != 0:
                    raise BenchError(
                        f"{name} failed (status {proc.returncode}): {_last_line(err[name])}"
                    )
                reports[name] = json.loads((tmp / f"{name}.json").read_text())
            torque = np.load(tmp / "torque.npy").tolist()
            plant_report = PlantReport.from_json(reports["plant"])
            assert plant_report.elapsed_s is not None
            elapsed = plant_report.elapsed_s  # the plant's own run, not its start
            ok = True
        finally:
            for proc in procs.values():  # also on a signal: the children stop with the bench
                if proc.poll() is None:
                    proc.terminate()
                    try:
                        proc.wait(timeout=5.0)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()
            recorder.close(ok)
            if log_bus is not None:
                log_bus.shutdown()
    return _report(
        cfg,
        reference,
        torque,
        EcuReport.from_json(reports["ecu"]),
        plant_report,
        TcuReport.from_json(reports["tcu"]),
        elapsed,
        {name: proc.pid for name, proc in procs.items()},
    )


def run_bench(
    cfg: HilConfig,
    strokes: int,
    log: str | Path | None = None,
    *,
    faults: Sequence[FaultSpec] = (),
    seed: int = 0,
) -> BenchRun:
    """``hil bench``: in this process on ``virtual``, else as three processes.

    The bus is resolved first (:func:`ecu.node.bus.resolve_bus`): python-can's own
    configuration counts when the configuration names no bus, and the node processes are
    given the bus that was resolved.
    """
    kwargs, _ = resolve_bus(cfg)
    if kwargs["interface"] == "virtual":
        return run_in_process(cfg, strokes, log, faults=faults, seed=seed)
    bus = cfg.bus.model_copy(
        update={"interface": kwargs["interface"], "channel": kwargs["channel"]}
    )
    cfg = cfg.model_copy(update={"bus": bus})
    return run_processes(cfg, strokes, log, faults=faults, seed=seed)
