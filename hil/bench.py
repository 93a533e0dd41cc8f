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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
from numpy.typing import NDArray

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EngineAir, EngineTorque, ThrottleAirCommand, TorqueRequest, signal
from ecu.config import dump_toml
from ecu.errors import EcuDobError
from ecu.model import stroke_period_s
from ecu.node import EcuApplication, NodeStats
from ecu.node.bus import open_node_bus as open_bus
from ecu.node.process import stop_with_parent
from ecu.node.recorder import FrameRecorder
from ecu.node.report import EcuReport, LatencySummary
from ecu.node.runner import send_all
from ecu.node.step import Outgoing
from ecu.report import Report, optional
from hil.config import HilConfig
from hil.nodes import PlantApplication, TcuApplication
from hil.nodes.pacing import run_events
from hil.nodes.plant import PlantReport
from hil.nodes.tcu import TcuReport
from hil.scenarios import reference_profile
from hil.simulate import make_plant, quantization_bound, simulate, tracking_metrics

Array = NDArray[np.float64]

LOG_EPOCH_S = 1_700_000_000.0
"""Time of crank event 0 in a lockstep log, s since 1970 (2023-11-14 22:13:20 UTC)."""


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
    faults: dict[str, int]
    frames_sent: dict[str, int]
    frames_received: dict[str, dict[str, int]]
    supervision: dict[str, dict[str, int]]
    assembly: dict[str, int]
    requests_missed: int
    receive_buffer_bytes: int | None
    processes: dict[str, int]
    rms_error_feedforward_only: float | None = optional()
    simulate_rms_error: float | None = optional()
    max_deviation_from_simulate: float | None = optional()
    deviation_bound: float | None = optional()
    deviation_bound_valid: bool | None = optional()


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

    @property
    def metrics(self) -> dict[str, object]:
        """The report as JSON (what ``--json`` writes)."""
        return self.report.to_json()


class BenchError(EcuDobError):
    """The bench could not run (a node failed to start or to report)."""


def check_bench_config(cfg: HilConfig) -> None:
    """Refuse what a bus cannot do: the ECU's own rules (:meth:`EcuApplication.check_config`)."""
    EcuApplication.check_config(cfg)


def _drain(bus: can.BusABC, handle: Callable[[can.Message], object]) -> int:
    n = 0
    while (msg := bus.recv(timeout=0.0)) is not None:
        handle(msg)
        n += 1
    return n


def run_in_process(cfg: HilConfig, strokes: int, log: str | Path | None = None) -> BenchRun:
    """The three nodes on a python-can ``virtual`` bus, in this process.

    ``lockstep`` runs on virtual time: crank event k is at k·T (T the stroke period at
    ``plant.rpm``), every frame of an event is received at that time, and the ECU's pairing
    deadline is a point on the same clock, reached when the bus has nothing more to deliver.
    The run is therefore the same on any machine; only the latency figures (wall time from
    the frame that completed a stroke to the command's ``send``) measure the machine.
    ``realtime`` runs on the wall clock, events every T.
    """
    check_bench_config(cfg)
    reference = reference_profile(cfg.scenario, strokes)
    plant = make_plant(cfg)
    u0 = plant.steady_air_for_torque(float(reference[0]))
    plant.reset_steady(u0)
    plant_app = PlantApplication(plant, u0, FrameCodec(), cfg.faults)
    ecu_app = EcuApplication(cfg, FrameCodec())
    tcu_app = TcuApplication(reference, cfg.preview_horizon, cfg.tcu.lead_strokes, FrameCodec())
    command_id = ecu_app.codec.frame_id(ThrottleAirCommand)

    buses = {name: open_bus(cfg) for name in ("plant", "ecu", "tcu", "log")}
    recorder = FrameRecorder(log)
    ecu_stats = NodeStats()
    other = NodeStats()
    ok = False
    realtime = cfg.plant.pacing == "realtime"
    period = stroke_period_s(cfg.plant.rpm, cfg.plant.cylinders)
    period_ns = round(period * 1e9)
    clock = {"t_ns": 0}  # virtual time in lockstep

    def now_ns() -> int:
        return time.perf_counter_ns() if realtime else clock["t_ns"]

    def to_ecu(m: can.Message) -> None:
        t_wall = time.perf_counter_ns()
        step = ecu_app.on_message(m, now_ns())
        if step.frames:
            # Latency is wall time from this frame's receipt to the send.
            send_all(buses["ecu"], [Outgoing(o.msg, t_wall) for o in step.frames], ecu_stats,
                     measured_id=command_id)  # fmt: skip

    def ecu_timer(t_ns: int) -> None:
        t_wall = time.perf_counter_ns()
        step = ecu_app.on_timer(t_ns)
        if step.frames:
            send_all(buses["ecu"], [Outgoing(o.msg, t_wall) for o in step.frames], ecu_stats,
                     measured_id=command_id)  # fmt: skip

    def pump() -> int:
        n = _drain(
            buses["tcu"], lambda m: send_all(buses["tcu"], tcu_app.on_message(m).frames, other)
        )
        n += _drain(buses["ecu"], to_ecu)
        if realtime:
            ecu_timer(time.perf_counter_ns())
        n += _drain(buses["plant"], plant_app.on_message)
        n += _drain(buses["log"], record)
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
            deadline = ecu_app.next_deadline_ns()
            if deadline is None or deadline >= horizon:
                return  # nothing can bring the command now: the plant will hold (a miss)
            clock["t_ns"] = max(clock["t_ns"], deadline)
            ecu_timer(clock["t_ns"])

    def event() -> None:
        if not realtime:
            clock["t_ns"] = plant_app.k * period_ns
        for frame in plant_app.event():
            buses["plant"].send(frame)
        pump()

    try:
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
        for bus in buses.values():
            bus.shutdown()

    ecu_report = ecu_app.report()
    ecu_report.latency = ecu_stats.latency_summary()
    run = _report(
        cfg,
        reference,
        plant_app.torque,
        ecu_report,
        plant_app.report(),
        tcu_app.report(),
        elapsed,
        {"bench": os.getpid()},
    )
    lg = ecu_app.log
    run.air_command = np.asarray(lg.air_command)
    run.disturbance = np.asarray(lg.disturbance)
    run.mode = np.asarray(lg.mode)
    return run


def _report(
    cfg: HilConfig,
    reference: Array,
    torque: list[float],
    ecu: EcuReport,
    plant: PlantReport,
    tcu: TcuReport,
    elapsed: float,
    processes: dict[str, int],
) -> BenchRun:
    strokes = len(torque)
    y = np.asarray(torque, dtype=float)
    r = reference[:strokes]
    settle = min(cfg.scenario.settle_strokes, max(0, strokes - 1))
    m = tracking_metrics(r, y, settle)
    offline = simulate(cfg, strokes) if strokes > cfg.scenario.settle_strokes else None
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
        faults=ecu.faults,
        frames_sent=_merge(ecu.frames_sent, plant.frames_sent, tcu.frames_sent),
        frames_received={"ecu": ecu.frames_received, "plant": plant.frames_received},
        supervision=ecu.supervision,
        assembly=ecu.assembly,
        requests_missed=ecu.requests_missed,
        receive_buffer_bytes=ecu.receive_buffer_bytes,
        processes=processes,
    )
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
        )
    nodes: dict[str, Report] = {"ecu": ecu, "plant": plant, "tcu": tcu}
    return BenchRun(report, r, y, sim, nodes=nodes)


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
    cfg: HilConfig, strokes: int, log: str | Path | None = None, *, start_timeout_s: float = 60.0
) -> BenchRun:
    """ECU, TCU and plant as three processes on ``cfg.bus``; this process records the log."""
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
        recorder = FrameRecorder(log)
        log_bus = open_bus(cfg) if log else None
        procs: dict[str, subprocess.Popen[str]] = {}
        ok = False
        try:
            err = {name: tmp / f"{name}.err" for name in ("ecu", "tcu", "plant")}
            procs["ecu"] = _spawn(
                [str(bindir / "ecu"), "run", *ecu_common, *idle, "--json", str(tmp / "ecu.json")],
                env,
                err["ecu"],
            )
            # One at a time: the TCU's first requests must find the ECU listening.
            _wait_ready(procs["ecu"], "ecu", start_timeout_s, err["ecu"])
            procs["tcu"] = _spawn(
                [str(bindir / "hil"), "tcu", *common, *idle, "--json", str(tmp / "tcu.json")],
                env,
                err["tcu"],
            )
            _wait_ready(procs["tcu"], "tcu", start_timeout_s, err["tcu"])
            procs["plant"] = _spawn(
                [
                    str(bindir / "hil"),
                    "plant",
                    *common,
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


def run_bench(cfg: HilConfig, strokes: int, log: str | Path | None = None) -> BenchRun:
    """``hil bench``: in this process on ``virtual``, else as three processes."""
    if cfg.bus.interface == "virtual":
        return run_in_process(cfg, strokes, log)
    return run_processes(cfg, strokes, log)
