"""``hil bench``: plant, TCU and ECU on one bus.

On python-can's ``virtual`` interface the three run in this process, stepped in a fixed
order (deterministic, lockstep or paced in real time). On any other interface (SocketCAN
``vcan0``, a real CAN adapter) they run as three processes — ``hil plant``, ``hil tcu`` and
``ecu run`` — and the bench gathers their reports.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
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
from ecu.bus.ranges import check_sent_ranges
from ecu.columns import StrokeCodes
from ecu.config import dump_toml
from ecu.control import ControllerOutput, Mode
from ecu.errors import ConfigError, EcuDobError
from ecu.model import stroke_period_s
from ecu.node import EcuApplication, NodeStats
from ecu.node.bus import open_node_bus as open_bus
from ecu.node.bus import resolve_bus, set_receive_buffer
from ecu.node.process import stop_with_parent
from ecu.node.recorder import FrameRecorder
from ecu.node.report import EcuReport, LatencySummary
from ecu.node.runner import send_all
from ecu.node.step import EcuStep, Step
from ecu.progress import progress_only
from ecu.report import Report, optional
from ecu.supervision import unwrap
from hil.config import HilConfig
from hil.faults import FaultInjector, FaultSpec, InjectingBus
from hil.nodes import PlantApplication, TcuApplication
from hil.nodes.pacing import run_events
from hil.nodes.plant import PlantReport
from hil.nodes.tcu import TcuReport
from hil.scenarios import reference_profile
from hil.simulate import (
    check_run_length,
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
    """``hil bench --json``: the keys of docs/reference/json.md, in this order.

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
    startup_s: float | None = optional()
    """Three processes: from starting the nodes to the plant's first crank event (the
    processes' start and the handshake), s."""
    ecu_restarts: list[dict[str, Any]] | None = optional()
    """Three processes with ``ecu-restart``: per restart the window, whether the new ECU
    started warm (``keep_alive``: why or why not) and its first crank event."""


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
    mode_by_stroke: Mapping[int, int] = field(default_factory=dict)
    spark_efficiency: Array | None = None
    """η_sp the plant applied to each segment's combustion (with the ignition path)."""
    feedforward_torque: Array | None = None
    """The offline simulation's torque with feed-forward only (no observer), N·m."""
    fault_windows: list[tuple[str, int, int]] = field(default_factory=list)
    """The windowed faults (``--fault KIND:FRAME@START+LENGTH``): (specification, first
    stroke, end stroke)."""
    cfg: HilConfig | None = None
    """The configuration it ran with (for the figure's title)."""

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
    """Refuse what the ECU cannot do on the bench's bus and matrix (``dbc/engine.dbc``)."""
    EcuApplication.check_config(cfg)
    check_sent_ranges(FrameCodec(), cfg)


def _drain(bus: can.BusABC, handle: Callable[[can.Message], object]) -> int:
    n = 0
    while (msg := bus.recv(timeout=0.0)) is not None:
        handle(msg)
        n += 1
    return n


class _FaultBook:
    """What the bench counts about the faults it injects: the commands the ECU made (for
    the limits), the modes (for recovery), exceptions that escaped a node, as running figures
    (a soak of 10⁶ strokes needs no series); with ``keep`` the mode of each stroke, a byte."""

    def __init__(self, cfg: HilConfig, faults: Sequence[FaultSpec], *, keep: bool) -> None:
        a = cfg.actuator
        self.lo, self.hi, self.rate = a.air_min_mg, a.air_max_mg, a.rate_max_mg
        self.out_of_limits = 0
        self.exceptions = 0
        self.worst_step = 0.0
        self._last: float | None = None
        self.keep = keep
        self.modes = StrokeCodes()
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
    on_stroke: Callable[[int], bool] | None = None,
    on_phase: Callable[[str, int], None] | None = None,
    listener: Callable[[can.Message], None] | None = None,
) -> BenchRun:
    """The three nodes on a python-can ``virtual`` bus, in this process.

    ``on_stroke(k)`` is asked before each crank event, ``k`` strokes done (progress); a true
    answer ends the run there, and the report is of the strokes done. ``on_phase(label,
    total)`` announces the offline simulation after the run (``on_stroke`` then counts its
    strokes). ``listener`` hears every frame on the bus (e.g. a
    :class:`~ecu.monitor.BusMonitor`), lockstep frames with their virtual time.

    Memory: ``series`` (``hil bench``) keeps the series behind the figures and runs the
    offline simulation, ≈ 0.4 kB per stroke (some 4 GB at the command line's cap,
    :data:`ecu.config.MAX_STROKES`); ``series=False`` keeps running figures only (no offline
    simulation): memory stays flat over a soak of 10⁶ strokes.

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
    codec = FrameCodec.for_bus  # each node its own codec (with bus.secoc: its freshness)
    plant_app = PlantApplication(plant, u0, codec(cfg.bus), cfg.faults, keep_series=series)
    ecu_app = EcuApplication(cfg, codec(cfg.bus), keep_log=series)
    retired: list[EcuReport] = []  # the ECUs before an ecu-restart
    tcu_app = TcuApplication(reference, cfg.preview_horizon, cfg.tcu.lead_strokes, codec(cfg.bus))
    check_run_length(cfg, strokes)
    plant_app.partners.started()  # one process: no start-up handshake to keep requests for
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
        if step.frames:
            # Latency is wall time from this frame's receipt to the send (the application's
            # own times are virtual); the status frame is packed after the command went out.
            send_all(buses["ecu"], step.frames, ecu_stats, measured_id=command_id,
                     t_ref_ns=t_wall)  # fmt: skip
        if isinstance(step, EcuStep):  # the bench's bookkeeping, after the send
            book.commands(step.outputs, cur["k"])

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
        if recording:
            n += _drain(buses["log"], record)
        if faults:
            _drain(
                raw["wire"], lambda _: None
            )  # the attacker's bus hears everyone: it keeps nothing
        return n

    def record(m: can.Message) -> None:
        if not realtime:
            # Lockstep logs carry the engine's stroke timing (virtual time from a fixed
            # epoch), so a player replays them at the real rate and reruns write the same file.
            m.timestamp = LOG_EPOCH_S + clock["t_ns"] / 1e9
        recorder(m)
        if listener is not None:
            listener(m)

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
            ecu_app = EcuApplication(cfg, codec(cfg.bus, after=ecu_app.codec), keep_log=series)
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

    recorder = FrameRecorder(log)  # removed by the finally below; a failed write stops the run
    # A bus that nobody reads costs a copy of every frame (python-can's virtual bus hands
    # each receiver its own): the log's only when there is a log or a listener, the
    # attacker's only with faults.
    recording = log is not None or listener is not None
    try:
        for name in ("plant", "ecu", "tcu") + ("log",) * recording + ("wire",) * bool(faults):
            raw[name] = open_bus(cfg)
        for name in ("plant", "ecu", "tcu"):
            buses[name] = (
                InjectingBus(raw[name], injector, lambda: cur["k"]) if faults else raw[name]
            )
        if recording:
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
            stop=lambda: recorder.failed or bool(on_stroke and on_stroke(plant_app.plant.k)),
        )
        pump()
        ok = plant_app.plant.k > 0  # stopped before the first stroke: nothing to report
    finally:
        for name, bus in raw.items():  # a wrapper's bus is shut down through the wrapper
            wrapper = buses.get(name)
            (wrapper if wrapper is not None else bus).shutdown()
        recorder.close(ok)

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
        on_stroke=on_stroke,
        on_phase=on_phase,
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
        self.settle, self.n, self.sum_sq, self.peak = settle, 0, 0.0, 0.0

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
            n = s("crc_errors", "auth_errors")
        elif f.kind == "skip-counter":
            n = s("out_of_sequence", "lost")
        elif f.kind == "out-of-range":
            n = s("out_of_range")
        elif f.kind == "babble":
            n = s("crc_errors", "auth_errors", "invalid_counter", "bad_length")
        elif f.kind == "spoof":  # SecOC refuses each forged frame; E2E only sees interleaving
            n = ecu.faults.get("spoof_suspected", 0) + s("auth_errors")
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
    on_stroke: Callable[[int], bool] | None = None,
    on_phase: Callable[[str, int], None] | None = None,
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
    offline = None
    if torque is not None and strokes > cfg.scenario.settle_strokes:
        if on_phase is not None:
            on_phase("offline simulation", (2 + cfg.spark.enabled) * strokes)
        # It covers the strokes the bench ran, also when the run was stopped.
        offline = simulate(cfg, strokes, on_stroke=progress_only(on_stroke))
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
    run = BenchRun(report, r, y, sim, nodes=nodes, spark_efficiency=eta, cfg=cfg)
    if offline is not None:
        run.feedforward_torque = offline.feedforward_only.torque[:strokes]
    return run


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
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,  # readiness is the handshake on the bus, not a line
            stderr=err,
            text=True,
            env=env,
            preexec_fn=stop_with_parent,  # orphans are stopped by the kernel
        )


def _last_line(path: Path) -> str:
    lines = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    line = lines[-1] if lines else "(no message)"
    for prefix in ("hil: error: ", "ecu: error: "):
        line = line.removeprefix(prefix)
    return line


@dataclass(frozen=True)
class _Life:
    """One run of the ECU process between ``ecu-restart`` windows: from crank event
    ``first``, ``strokes`` strokes (its ``--strokes`` budget: it stops by itself before the
    next window)."""

    first: int
    strokes: int
    window: tuple[int, int] | None = None
    """The window before it, [start, end) (None for the first run)."""


def _ecu_lives(faults: Sequence[FaultSpec], strokes: int) -> list[_Life]:
    """The ECU's runs for the ``ecu-restart`` windows of ``faults`` (one-line
    :class:`ConfigError` for what a process restart cannot do)."""
    windows = []
    for f in faults:
        if f.kind != "ecu-restart":
            continue
        if f.rate is not None:
            raise ConfigError(
                f"--fault {f.text}: across processes the ECU restarts in windows "
                "(ecu-restart:ecu@START+LENGTH), not at random"
            )
        if not (f.start >= 1 and f.length >= 1 and f.end < strokes):
            raise ConfigError(
                f"--fault {f.text}: the ECU must run before and after the window "
                f"(1 ≤ START, LENGTH ≥ 1, START + LENGTH < --strokes {strokes})"
            )
        windows.append((f.start, f.end))
    windows.sort()
    for (_, end), (start, _) in itertools.pairwise(windows):
        if start <= end:
            raise ConfigError("--fault ecu-restart: the windows must not touch or overlap")
    lives, first, before = [], 0, None
    for start, end in windows:
        lives.append(_Life(first, start - first, before))
        first, before = end, (start, end)
    lives.append(_Life(first, strokes - first, before))
    return lives


class _Watch:
    """What the bench sees on the bus during a multi-process run: the engine's crank
    events (the clock of the log and of the fault windows), the ECU's commands (for the
    limits and the recovery, as the in-process bench counts them) and the log.

    In lockstep the log is stamped on the stroke timing of the configured engine speed, as
    in the in-process bench: every frame at ``LOG_EPOCH_S + n·T``, n the crank events seen
    so far (a stroke-index jump of a restarting plant is one event; a late frame of an
    earlier stroke does not move the clock), so ``can.player`` or ``canplayer`` replay it
    at the real rate. In real time the frames keep their receive time.
    """

    _MAX_STEP = 64  # a larger stroke-index jump is the plant restarting its count

    def __init__(
        self,
        cfg: HilConfig,
        recorder: FrameRecorder,
        book: _FaultBook | None,
    ) -> None:
        self.codec = FrameCodec.for_bus(cfg.bus)  # with the keys: it reads secured frames
        self.recorder = recorder
        self.book = book
        self.lockstep = cfg.plant.pacing == "lockstep"
        self.period_s = stroke_period_s(cfg.plant.rpm, cfg.plant.cylinders)
        self.events = {self.codec.frame_id(EngineTorque), self.codec.frame_id(EngineAir)}
        self.command = self.codec.frame_id(ThrottleAirCommand)
        self.n = -1  # crank events seen, less one
        self.index: int | None = None  # the newest stroke index (unwrapped)
        self.last_target: int | None = None
        self.frames = 0

    def __call__(self, msg: can.Message) -> None:
        self.frames += 1
        arb = msg.arbitration_id
        if arb in self.events:
            self._event(msg)
        elif arb == self.command and self.book is not None:
            self._command(msg)
        if self.lockstep:
            msg.timestamp = LOG_EPOCH_S + max(self.n, 0) * self.period_s
        self.recorder(msg)

    def _event(self, msg: can.Message) -> None:
        frame = self.codec.decode(msg)
        if not frame.ok or not isinstance(frame.value, EngineTorque | EngineAir):
            return
        if self.index is None:
            self.index, self.n = frame.value.stroke, 0
            return
        k = unwrap(frame.value.stroke, self.index)
        step = k - self.index
        if 0 < step <= self._MAX_STEP:
            self.n += step
            self.index = k
        elif abs(step) > self._MAX_STEP:
            self.n += 1
            self.index = k

    def _command(self, msg: can.Message) -> None:
        frame = self.codec.decode(msg)
        cmd = frame.value
        if not frame.ok or not isinstance(cmd, ThrottleAirCommand) or self.book is None:
            return
        target = cmd.target_stroke
        last = self.last_target
        if last is not None and unwrap(target, last) != last + 1:
            self.book._last = None  # a command the bench did not see: no step across the gap
        self.last_target = target
        mode = Mode(cmd.mode) if cmd.mode in Mode._value2member_map_ else Mode.LIMP
        out = ControllerOutput(
            k=max(self.n, 0), target_stroke=target, air_command=float(cmd.air_mg),
            feedforward=math.nan, disturbance=math.nan, applied_disturbance=math.nan,
            equivalent_input=math.nan, bumpless_offset=0.0, mode=mode, limited=False,
        )  # fmt: skip
        self.book.commands((out,), max(self.n, 0))


def _node_json(path: Path, name: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BenchError(f"{name} wrote no report ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise BenchError(f"{name} wrote no report (not a JSON object)")
    return data


def run_processes(
    cfg: HilConfig,
    strokes: int,
    log: str | Path | None = None,
    *,
    faults: Sequence[FaultSpec] = (),
    seed: int = 0,
    start_timeout_s: float = 120.0,
) -> BenchRun:
    """ECU, TCU and plant as three processes on ``cfg.bus``; this process watches the bus.

    The three start at once; readiness is the start-up handshake on the bus, not a line or
    a sleep: the ECU announces itself (``EcuStatus``) until the first crank event, the TCU
    answers each announcement with its first requests, and the plant starts when it has
    heard the ECU and, after it, those requests (at most ``start_timeout_s``; then it stops
    with one line naming who is missing). In lockstep the plant also paces the TCU: an
    event waits until the request the ECU needs then is in, so the TCU is never behind.

    ``faults`` go to the node that sends the frame (the plant also applies the command's
    faults, on the wire between ECU and plant, and sends the attacker's, babbling and flood
    frames). ``ecu-restart:ecu@S+L`` stops the ECU process after stroke S − 1 (its stroke
    budget) and starts a new one when the engine reaches stroke S + L − 1, warm from the
    operating point the first one kept (``ecu run --keep-alive``); in lockstep the plant
    waits for the new ECU to announce itself before event S + L. This process records the
    log and, with faults, the commands on the bus (limits, recovery), as the in-process
    bench does.
    """
    lives = _ecu_lives(faults, strokes)
    to_tcu = [f.text for f in faults if f.frame == TorqueRequest.NAME or f.kind == "tcu-silent"]
    to_plant = [f.text for f in faults if f.text not in to_tcu]
    fault_args = {
        "plant": [a for t in to_plant for a in ("--fault", t)] + ["--seed", str(seed)],
        "tcu": [a for t in to_tcu for a in ("--fault", t)] + ["--seed", str(seed)],
    }
    check_bench_config(cfg)
    check_run_length(cfg, strokes)
    reference = reference_profile(cfg.scenario, strokes)
    book = _FaultBook(cfg, faults, keep=False) if faults else None
    with tempfile.TemporaryDirectory(prefix="ecu-dob-bench-") as tmpdir:
        tmp = Path(tmpdir)
        # Each node is given what it owns: the ECU its own sections, the world all of them.
        cfg_path = tmp / "config.toml"
        cfg_path.write_text(dump_toml(cfg), encoding="utf-8")
        ecu_cfg_path = tmp / "ecu.toml"
        ecu_cfg_path.write_text(dump_toml(cfg.ecu_only()), encoding="utf-8")
        bindir = Path(sys.executable).parent
        common = ["--config", str(cfg_path), "--strokes", str(strokes)]
        env = dict(os.environ)
        # A safety net only (the nodes stop after their strokes): generous, because the bus
        # is quiet while the plant waits out its command timeout in an ecu-restart window.
        idle = ["--idle-timeout", str(max(120.0, 4 * cfg.plant.command_timeout_ms / 1000.0))]
        keep = tmp / "ecu-keep-alive.json"
        procs: dict[str, subprocess.Popen[str]] = {}
        ecus: list[subprocess.Popen[str]] = []
        err = {name: tmp / f"{name}.err" for name in ("tcu", "plant")}
        ok = False
        watch_bus: can.BusABC | None = None
        recorder = FrameRecorder(log)

        def spawn_ecu(i: int) -> None:
            life = lives[i]
            name = "ecu" if i == 0 else f"ecu.{i + 1}"
            err[name] = tmp / f"{name}.err"
            argv = [str(bindir / "ecu"), "run", "--config", str(ecu_cfg_path),
                    "--strokes", str(life.strokes), *idle, "--keep-alive", str(keep),
                    "--json", str(tmp / f"{name}.json")]  # fmt: skip
            procs[name] = _spawn(argv, env, err[name])
            ecus.append(procs[name])

        def fail_fast() -> None:
            """A node that failed before the plant finished: its own message, at once."""
            for name, proc in procs.items():
                if name != "plant" and proc.poll() not in (None, 0):
                    raise BenchError(
                        f"{name} failed (status {proc.returncode}): {_last_line(err[name])}"
                    )

        try:
            watch_bus = open_bus(cfg) if (log or faults) else None
            if watch_bus is not None:
                set_receive_buffer(watch_bus, cfg.ecu.receive_buffer_bytes)
            watch = _Watch(cfg, recorder, book)
            t_spawn = time.monotonic()
            spawn_ecu(0)
            procs["tcu"] = _spawn(
                [str(bindir / "hil"), "tcu", *common, *idle, *fault_args["tcu"],
                 "--json", str(tmp / "tcu.json")],
                env, err["tcu"],
            )  # fmt: skip
            procs["plant"] = _spawn(
                [str(bindir / "hil"), "plant", *common, *fault_args["plant"],
                 "--start-timeout", f"{start_timeout_s:g}", "--json", str(tmp / "plant.json"),
                 "--torque-out", str(tmp / "torque.npy")],
                env, err["plant"],
            )  # fmt: skip
            restarts: list[dict[str, Any]] = []
            next_check = 0.0
            while True:
                if watch_bus is not None:
                    msg = watch_bus.recv(timeout=0.02)
                    if msg is not None:
                        watch(msg)
                else:
                    time.sleep(0.05)
                if (now := time.monotonic()) < next_check:
                    continue  # the children are looked at every 50 ms, not at every frame
                next_check = now + 0.05
                if procs["plant"].poll() is not None:
                    break
                fail_fast()
                i = len(ecus)
                # The ECU stopped before its window; it comes back at the window's end.
                if i < len(lives) and ecus[-1].poll() is not None and watch.n + 1 >= lives[i].first:
                    spawn_ecu(i)
                    restarts.append({"window": list(lives[i].window or ())})
            t_plant_end = time.monotonic()
            if procs["plant"].returncode != 0:
                fail_fast()
                status = procs["plant"].returncode
                raise BenchError(f"plant failed (status {status}): {_last_line(err['plant'])}")
            for proc in procs.values():
                try:  # the others stop after their last stroke; else SIGTERM: in order
                    proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    proc.terminate()
                    proc.wait(timeout=30.0)
            if watch_bus is not None:
                while (msg := watch_bus.recv(timeout=0.2)) is not None:
                    watch(msg)
            reports: dict[str, dict[str, Any]] = {}
            for name, proc in procs.items():
                if proc.returncode != 0:
                    raise BenchError(
                        f"{name} failed (status {proc.returncode}): {_last_line(err[name])}"
                    )
                reports[name] = _node_json(tmp / f"{name}.json", name)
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
            if watch_bus is not None:
                watch_bus.shutdown()
            recorder.close(ok)
    ecu_names = ["ecu"] + [f"ecu.{i + 1}" for i in range(1, len(ecus))]
    ecu_report = EcuReport.from_json(reports[ecu_names[-1]])
    for name in reversed(ecu_names[:-1]):
        ecu_report = ecu_report.merged(EcuReport.from_json(reports[name]))
    for entry, name in zip(restarts, ecu_names[1:], strict=True):
        ka = reports[name].get("keep_alive", {})
        entry.update(warm=bool(ka.get("restored")), keep_alive=ka.get("reason"),
                     first_stroke=ka.get("first_stroke"))  # fmt: skip
    tcu_json = reports["tcu"]
    run = _report(
        cfg,
        reference,
        torque,
        ecu_report,
        plant_report,
        TcuReport.from_json(tcu_json),
        elapsed,
        {name: proc.pid for name, proc in procs.items()},
    )
    rep = run.report
    rep.startup_s = max(0.0, t_plant_end - t_spawn - elapsed)
    if restarts:
        rep.ecu_restarts = restarts
    if faults and book is not None:
        book.close(strokes)
        injected = _merge(plant_report.faults_by_injector or {},
                          tcu_json.get("faults_injected") or {})  # fmt: skip
        for life in lives[1:]:
            assert life.window is not None
            injected["ecu-restart"] = injected.get("ecu-restart", 0) + (
                life.window[1] - life.window[0]
            )
        rep.faults.injected = injected
        rep.faults.detected = detected(faults, ecu_report, rep, plant_report)
        rep.commands_out_of_limits = book.out_of_limits
        rep.worst_command_step_mg = book.worst_step
        rep.recovery_strokes = {k: int(v) for k, v in book.per_kind(book.recovery).items()}
        rep.worst_command_step_in_faults_mg = book.per_kind(book.worst_in)
    return run


def run_bench(
    cfg: HilConfig,
    strokes: int,
    log: str | Path | None = None,
    *,
    faults: Sequence[FaultSpec] = (),
    seed: int = 0,
    **in_process: Any,
) -> BenchRun:
    """``hil bench``: in this process on ``virtual``, else as three processes.

    ``in_process``: the hooks of :func:`run_in_process` (``on_stroke``, ``on_phase``,
    ``listener``), used when the bench runs in this process (:func:`runs_in_process`).

    The bus is resolved first (:func:`ecu.node.bus.resolve_bus`): python-can's own
    configuration counts when the configuration names no bus, and the node processes are
    given the bus that was resolved.

    Examples
    --------
    Plant, TCU and ECU on python-can's ``virtual`` bus, the same 400 strokes as
    ``simulate(cfg, 400)``: the CAN rounding moves the torque by a few mN·m.

    >>> from hil.bench import run_bench
    >>> from hil.config import load_config
    >>> run = run_bench(load_config(overrides=["bus.interface=virtual"]), 400)
    >>> r = run.report
    >>> r.final_mode, r.deadline_misses, round(r.rms_error, 2), round(r.simulate_rms_error, 2)
    ('OBSERVER_ACTIVE', 0, 5.45, 5.45)
    >>> r.frames_sent["ThrottleAirCommand"], round(r.max_deviation_from_simulate, 3)
    (400, 0.006)
    """
    kwargs, _ = resolve_bus(cfg)
    if kwargs["interface"] == "virtual":
        run = run_in_process(cfg, strokes, log, faults=faults, seed=seed, **in_process)
    else:
        bus = cfg.bus.model_copy(
            update={"interface": kwargs["interface"], "channel": kwargs["channel"]}
        )
        cfg = cfg.model_copy(update={"bus": bus})
        run = run_processes(cfg, strokes, log, faults=faults, seed=seed)
    run.fault_windows = [(f.text, f.start, f.end) for f in faults if f.rate is None]
    return run


def runs_in_process(cfg: HilConfig) -> bool:
    """``hil bench`` runs the three nodes in this process (the bus resolves to ``virtual``)."""
    return bool(resolve_bus(cfg)[0]["interface"] == "virtual")
