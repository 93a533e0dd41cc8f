"""hil monitor: the dashboard from a recorded stream, and live from a bus."""

from __future__ import annotations

import io
from pathlib import Path

import can
from rich.console import Console

from hil.cli import main as hil_main
from hil.monitor import BusMonitor, play, render, watch
from hil.replay import read_log

DATA = Path(__file__).resolve().parent / "data"


def _text(mon: BusMonitor) -> str:
    console = Console(file=io.StringIO(), width=110, record=True, color_system=None)
    console.print(render(mon, "test"))
    return console.export_text()


def test_the_dashboard_renders_a_recorded_stream():
    mon = BusMonitor()
    msgs = read_log(DATA / "mvem_faults.csv")
    play(mon, msgs)
    s = mon.state
    assert s.frames["EngineTorque"] == sum(1 for m in msgs if m.arbitration_id == 0x100)
    assert s.stroke == 399 and s.rejected["crc_error"] == 4  # the log's corrupted frames
    assert s.modes["OBSERVER_HELD"] > 0 and s.late_commands == 0
    text = _text(mon)
    for needle in ("stroke 399", "OBSERVER_ACTIVE", "crc_error", "EngineAir", "rms(torque"):
        assert needle in text, needle
    assert abs(mon.rate_hz("EngineTorque") - 50.0) < 0.5  # the log's stroke timing, 1500 rpm


def test_live_from_a_bus():
    rx = can.Bus(interface="virtual", channel="monitor-test")
    tx = can.Bus(interface="virtual", channel="monitor-test")
    try:
        for m in read_log(DATA / "dem_nominal_sine.log")[:400]:
            tx.send(m)
        mon = BusMonitor()
        watch(rx, mon, refresh_hz=20.0, duration_s=0.5)
    finally:
        rx.shutdown()
        tx.shutdown()
    assert sum(mon.state.frames.values()) == 400
    assert mon.state.command is not None and mon.state.disturbance is not None


def test_monitor_command_on_a_log(capfd):
    assert hil_main(["monitor", "--log", str(DATA / "mvem_gearshift.blf")]) == 0
    assert "ecu-dob monitor" in capfd.readouterr().out
