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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from ecu.bus.codec import FrameCodec
from ecu.config import dump_toml
from ecu.errors import ConfigError, EcuDobError
from hil.config import HilConfig
from ecu.model import stroke_period_s
from ecu.node import EcuApplication, NodeStats
from ecu.node.bus import open_node_bus as open_bus
from ecu.node.recorder import FrameRecorder
from ecu.node.runner import send_all
from hil.nodes import PlantApplication, TcuApplication
from hil.scenarios import reference_profile
from hil.simulate import make_plant, quantization_bound, simulate, tracking_metrics


@dataclass
class BenchRun:
    """What a bench run produced: the JSON metrics and the series behind them."""

    metrics: dict[str, Any]
    reference: np.ndarray
    torque: np.ndarray
    simulate_torque: np.ndarray | None
    air_command: np.ndarray | None = None
    disturbance: np.ndarray | None = None
    mode: np.ndarray | None = None


class BenchError(EcuDobError):
    """The bench could not run (a node failed to start or to report)."""


def check_bench_config(cfg: HilConfig) -> None:
    """Refuse what a bus cannot do."""
    if cfg.observer.transport_delay != 1:
        raise ConfigError(
            "observer.transport_delay must be 1 on a bus: the torque of stroke k is known at "
            "crank event k, so the command can only be for stroke k+1"
        )


def _drain(bus: can.BusABC, handle: Callable[[can.Message], object]) -> int:
    n = 0
    while (msg := bus.recv(timeout=0.0)) is not None:
        handle(msg)
        n += 1
    return n


def run_in_process(cfg: HilConfig, strokes: int, log: str | Path | None = None) -> BenchRun:
    """The three nodes on a python-can ``virtual`` bus, in this process."""
    check_bench_config(cfg)
    reference = reference_profile(cfg.scenario, strokes)
    plant = make_plant(cfg)
    u0 = plant.steady_air_for_torque(float(reference[0]))
    plant.reset_steady(u0)
    plant_app = PlantApplication(plant, u0, FrameCodec(), cfg.faults)
    ecu_app = EcuApplication(cfg, FrameCodec())
    tcu_app = TcuApplication(reference, cfg.preview_horizon, cfg.tcu.lead_strokes, FrameCodec())
    command_id = ecu_app.codec.frame_id("ThrottleAirCommand")

    buses = {name: open_bus(cfg) for name in ("plant", "ecu", "tcu", "log")}
    recorder = FrameRecorder(log)
    ecu_stats = NodeStats()
    other = NodeStats()
    ok = False
    realtime = cfg.plant.pacing == "realtime"
    period = stroke_period_s(cfg.plant.rpm)
    timeout_s = cfg.plant.command_timeout_ms / 1000.0

    def pump() -> int:
        n = _drain(buses["tcu"], lambda m: send_all(buses["tcu"], tcu_app.on_message(m), other))
        n += _drain(
            buses["ecu"],
            lambda m: send_all(
                buses["ecu"],
                ecu_app.on_message(m, time.perf_counter_ns()),
                ecu_stats,
                measured_id=command_id,
            ),
        )
        send_all(
            buses["ecu"],
            ecu_app.on_timer(time.perf_counter_ns()),
            ecu_stats,
            measured_id=command_id,
        )
        n += _drain(buses["plant"], lambda m: plant_app.on_message(m))
        n += _drain(buses["log"], recorder)
        return n

    try:
        send_all(buses["tcu"], tcu_app.prefill(), other)
        t0 = time.perf_counter()
        for k in range(strokes):
            if realtime:
                # Crank event k at t0 + k·T; the bus is served until then.
                t_event = t0 + k * period
                while (now := time.perf_counter()) < t_event:
                    if pump() == 0:
                        time.sleep(min(0.0005, t_event - now))
            for frame in plant_app.event():
                buses["plant"].send(frame)
            pump()
            if not realtime:
                # Lockstep: wait for the command of the next segment (or time out: a miss).
                t_wait = time.perf_counter() + timeout_s
                while not plant_app.has_command(k + 1) and time.perf_counter() < t_wait:
                    if pump() == 0:
                        time.sleep(0.0002)
        elapsed = time.perf_counter() - t0
        pump()
        ok = True
    finally:
        recorder.close(ok)
        for bus in buses.values():
            bus.shutdown()

    run = _report(
        cfg,
        reference,
        plant_app.torque,
        ecu_app,
        plant_app.summary(),
        tcu_app.summary(),
        ecu_stats,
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
    reference: np.ndarray,
    torque: list[float],
    ecu: EcuApplication | dict[str, Any],
    plant: dict[str, Any],
    tcu: dict[str, Any],
    ecu_stats: NodeStats | dict[str, Any],
    elapsed: float,
    processes: dict[str, int],
) -> BenchRun:
    strokes = len(torque)
    y = np.asarray(torque, dtype=float)
    r = reference[:strokes]
    settle = min(cfg.scenario.settle_strokes, max(0, strokes - 1))
    m = tracking_metrics(r, y, settle)
    offline = simulate(cfg, strokes) if strokes > cfg.scenario.settle_strokes else None
    ecu_summary = ecu.summary() if isinstance(ecu, EcuApplication) else ecu
    latency = (
        ecu_stats.latency_summary() if isinstance(ecu_stats, NodeStats) else ecu_stats["latency"]
    )
    out: dict[str, Any] = {
        "scenario": cfg.scenario.kind,
        "interface": cfg.bus.interface,
        "pacing": cfg.plant.pacing,
        "rms_error": m["rms_error"],
        "peak_error": m["peak_error"],
        "strokes": strokes,
        "strokes_per_s": strokes / elapsed if elapsed > 0 else None,
        "latency": latency,
        "deadline_misses": plant["deadline_misses"],
        "late_commands": plant["late_commands"],
        "faults_injected": plant["faults_injected"],
        "modes": ecu_summary["modes"],
        "final_mode": ecu_summary["final_mode"],
        "faults": ecu_summary["faults"],
        "frames_sent": _merge(ecu_summary["frames_sent"], plant["frames_sent"], tcu["frames_sent"]),
        "frames_received": {
            "ecu": ecu_summary["frames_received"],
            "plant": plant["frames_received"],
        },
        "supervision": ecu_summary["supervision"],
        "assembly": ecu_summary["assembly"],
        "requests_missed": ecu_summary["requests_missed"],
        "receive_buffer_bytes": ecu_summary.get("receive_buffer_bytes"),
        "processes": processes,
    }
    sim = None
    if offline is not None:
        sim = offline.with_observer.torque[:strokes]
        res = _resolutions()
        out.update(
            {
                "rms_error_feedforward_only": offline.metrics["rms_error_feedforward_only"],
                "simulate_rms_error": offline.metrics["rms_error"],
                "max_deviation_from_simulate": float(np.max(np.abs(y[settle:] - sim[settle:]))),
                "deviation_bound": quantization_bound(cfg, r, res),
                # The bound holds for the linear, undisturbed loop only: no actuator limit
                # reached, nothing lost on the bus, the observer active throughout.
                "deviation_bound_valid": (
                    int(offline.metrics["limited_strokes"]) == 0
                    and not plant.get("faults_injected")
                    and ecu_summary["modes"]["OBSERVER_ACTIVE"] == strokes
                    and ecu_summary["requests_missed"] == 0
                    and plant["deadline_misses"] == 0
                ),
            }
        )
    return BenchRun(out, r, y, sim)


def _resolutions() -> dict[str, float]:
    """The CAN resolution at each point the bus quantises, from the DBC."""
    c = FrameCodec()
    return {
        "torque": c.resolution("EngineTorque", "IndicatedTorque"),
        "air": c.resolution("EngineAir", "ThrottleAirMass"),
        "command": c.resolution("ThrottleAirCommand", "AirMassCommand"),
        "reference": c.resolution("TorqueRequest", "TorqueRequest"),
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
        return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, text=True, env=env)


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
        cfg_path = tmp / "config.toml"
        cfg_path.write_text(dump_toml(cfg), encoding="utf-8")
        bindir = Path(sys.executable).parent
        common = ["--config", str(cfg_path), "--strokes", str(strokes)]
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
                [str(bindir / "ecu"), "run", *common, *idle, "--json", str(tmp / "ecu.json")],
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
            reports = {}
            for name, proc in procs.items():
                if proc.returncode != 0:
                    raise BenchError(
                        f"{name} failed (status {proc.returncode}): {_last_line(err[name])}"
                    )
                reports[name] = json.loads((tmp / f"{name}.json").read_text())
            torque = np.load(tmp / "torque.npy").tolist()
            elapsed = float(reports["plant"]["elapsed_s"])  # the plant's own run, not its start
            ok = True
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            recorder.close(ok)
            if log_bus is not None:
                log_bus.shutdown()
    ecu = reports["ecu"]
    return _report(
        cfg,
        reference,
        torque,
        ecu,
        reports["plant"],
        reports["tcu"],
        ecu,
        elapsed,
        {name: proc.pid for name, proc in procs.items()},
    )


def run_bench(cfg: HilConfig, strokes: int, log: str | Path | None = None) -> BenchRun:
    """``hil bench``: in this process on ``virtual``, else as three processes."""
    if cfg.bus.interface == "virtual":
        return run_in_process(cfg, strokes, log)
    return run_processes(cfg, strokes, log)
