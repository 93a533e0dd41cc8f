"""The bench: plant ↔ TCU ↔ ECU on python-can buses, against the offline simulation."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu.bus.codec import DEFAULT_DBC_PATH, FrameCodec
from ecu.node import EcuApplication
from hil.bench import run_bench
from hil.cli import main as hil_main
from hil.config import load_config
from tests.conftest import needs_netns

# Small sine: no actuator limit is reached, so the loop is linear and the bound applies.
LINEAR = ["scenario.kind=sine", "scenario.amplitude=5", "scenario.torque=150"]


@pytest.fixture(scope="module")
def linear_run():
    return run_bench(load_config(overrides=LINEAR), 600)


def test_bench_equals_simulate_within_the_can_resolution_bound(linear_run):
    m = linear_run.metrics
    assert m["deviation_bound_valid"]
    assert 0.0 < m["max_deviation_from_simulate"] <= m["deviation_bound"]
    assert m["deviation_bound"] < 0.05  # N·m: 0.01 N·m torque and 0.02 mg air resolution
    # the quantisation is real: bench and simulation are not bit-identical
    assert not np.array_equal(linear_run.torque, linear_run.simulate_torque)
    assert m["rms_error"] == pytest.approx(m["simulate_rms_error"], abs=m["deviation_bound"])


def test_bench_json_contract(linear_run):
    m = linear_run.metrics
    for key in (
        "rms_error",
        "rms_error_feedforward_only",
        "peak_error",
        "strokes",
        "strokes_per_s",
        "latency",
        "deadline_misses",
        "modes",
        "final_mode",
        "faults",
        "frames_sent",
        "frames_received",
        "processes",
    ):
        assert key in m, key
    assert set(m["latency"]) == {"p50_us", "p99_us", "max_us"}
    assert 0 < m["latency"]["p50_us"] <= m["latency"]["p99_us"] <= m["latency"]["max_us"]
    assert m["strokes"] == 600 and m["deadline_misses"] == 0
    assert m["modes"]["OBSERVER_ACTIVE"] == 600 and m["final_mode"] == "OBSERVER_ACTIVE"
    assert m["frames_sent"]["ThrottleAirCommand"] == 600
    assert m["frames_sent"]["EngineTorque"] == m["frames_received"]["ecu"]["EngineTorque"]
    assert m["processes"] == {"bench": __import__("os").getpid()}
    assert m["rms_error"] < m["rms_error_feedforward_only"]


@pytest.mark.parametrize("ext", [".blf", ".asc", ".log", ".csv", ".trc"])
def test_log_is_readable_by_python_can_and_decodable_by_cantools(tmp_path: Path, ext):
    path = tmp_path / f"bench{ext}"
    run = run_bench(load_config(overrides=LINEAR), 60, log=path)
    db = cantools.database.load_file(DEFAULT_DBC_PATH)
    names: dict[str, int] = {}
    strokes = set()
    for msg in can.LogReader(str(path)):
        if msg.is_error_frame or not msg.dlc:
            continue
        dbmsg = db.get_message_by_frame_id(msg.arbitration_id)
        decoded = dbmsg.decode(msg.data)
        names[dbmsg.name] = names.get(dbmsg.name, 0) + 1
        if dbmsg.name == "EngineTorque":
            strokes.add(decoded["StrokeIndex"])
    assert names == run.metrics["frames_sent"]
    assert strokes == set(range(60))
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_faults_walk_the_ladder_and_come_back(tmp_path: Path):
    cfg = load_config(
        overrides=[
            *LINEAR,
            "faults.torque_drop=[[200,202],[300,310],[400,470]]",
            "faults.air_corrupt=[[500,503]]",
        ]
    )
    run = run_bench(cfg, 650)
    m = run.metrics
    assert all(m["modes"][mode] > 0 for mode in m["modes"])
    assert m["final_mode"] == "OBSERVER_ACTIVE"
    assert m["supervision"]["EngineAir"]["crc_errors"] == 3
    assert m["faults_injected"] == {"EngineTorque_dropped": 82, "EngineAir_corrupted": 3}
    assert m["faults"]["torque_timeout"] > 0 and m["faults"]["crc_error"] == 3
    assert run.air_command is not None
    assert np.all(
        (run.air_command >= cfg.actuator.air_min_mg) & (run.air_command <= cfg.actuator.air_max_mg)
    )
    assert np.max(np.abs(np.diff(run.air_command))) <= cfg.actuator.rate_max_mg + 1e-9
    # no stroke was skipped: the ECU answered every crank event
    assert m["strokes"] == 650 and m["deadline_misses"] == 0
    # back in observer mode the torque follows the reference again
    assert np.max(np.abs(run.torque[-50:] - run.reference[-50:])) < 5.0


def test_realtime_pacing_is_paced():
    cfg = load_config(overrides=[*LINEAR, "plant.pacing=realtime", "plant.rpm=6000"])
    m = run_bench(cfg, 60).metrics  # 5 ms per stroke
    assert m["strokes"] == 60
    assert m["strokes_per_s"] < 1.2 * 200.0  # paced: not faster than the crank
    # in one process the ECU answers inside the same pump: never late
    assert m["deadline_misses"] == 0


@settings(max_examples=200, deadline=None)
@given(
    frames=st.lists(
        st.tuples(
            st.sampled_from([0x100, 0x101, 0x120, 0x110, 0x7FF]), st.binary(min_size=0, max_size=8)
        ),
        max_size=40,
    )
)
def test_ecu_never_raises_on_garbage(frames):
    app = _app()
    for arb, data in frames:
        out = app.on_message(can.Message(arbitration_id=arb, data=data, is_extended_id=False), 1)
        for o in out.frames:
            assert o.msg.dlc == 8
        app.on_timer(10**12)


_APP_CFG = load_config()
_CODEC = FrameCodec()


def _app() -> EcuApplication:
    return EcuApplication(_APP_CFG, _CODEC)


def test_ecu_answers_every_stroke_with_limits_even_when_requests_stop():
    codec = FrameCodec()
    app = EcuApplication(load_config(), FrameCodec())
    cmds = []
    for k in range(80):
        if k < 10:
            app.on_message(
                codec.encode("TorqueRequest", {"TargetStroke": k + 3, "TorqueRequest": 100.0}), 0
            )
        app.on_message(
            codec.encode(
                "EngineTorque", {"StrokeIndex": k, "IndicatedTorque": 100.0, "Cylinder": 1}
            ),
            0,
        )
        out = app.on_message(
            codec.encode(
                "EngineAir", {"StrokeIndex": k, "ThrottleAirMass": 262.0, "EngineSpeed": 1500.0}
            ),
            0,
        )
        cmd = codec.decode(out.frames[0].msg)
        cmds.append((cmd.signals["TargetStroke"], cmd.signals["Mode"]))
    assert [t for t, _ in cmds] == list(range(1, 81))
    assert cmds[5][1] == 0 and cmds[-1][1] == 3  # requests stopped at 10+3: limp by now
    assert app.schedule.missed > 0


def test_bench_refuses_the_papers_idealised_loop(capfd):
    assert hil_main(["bench", "--set", "observer.transport_delay=0", "--strokes", "10"]) == 2
    assert "transport_delay must be 1" in capfd.readouterr().err


@needs_netns
def test_three_processes_on_a_real_socket_bus(tmp_path: Path):
    """ECU, TCU and plant as processes on python-can's udp_multicast, inside a network
    namespace made for this test (its loopback only: no traffic leaves it)."""
    out = tmp_path / "bench.json"
    log = tmp_path / "bench.asc"
    hil = Path(sys.executable).parent / "hil"
    script = (
        "set -e; ip link set lo up; ip route add 224.0.0.0/4 dev lo; "
        f"{hil} bench --strokes 300 --set bus.interface=udp_multicast "
        "--set bus.channel=239.74.163.2 --set tcu.lead_strokes=30 "
        + " ".join(f"--set {s}" for s in LINEAR)
        + f" --json {out} --log {log}"
    )
    r = subprocess.run(
        ["unshare", "-n", "bash", "-c", script],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads(out.read_text())
    assert set(m["processes"]) == {"ecu", "plant", "tcu"}
    assert len(set(m["processes"].values())) == 3
    assert m["strokes"] == 300 and m["final_mode"] == "OBSERVER_ACTIVE"
    assert m["deadline_misses"] == 0
    # the separate processes compute what the in-process bench computes
    assert m["requests_missed"] == 0
    assert m["deviation_bound_valid"]
    assert m["max_deviation_from_simulate"] <= m["deviation_bound"]
    assert math.isfinite(m["latency"]["p99_us"])
    assert sum(1 for _ in can.LogReader(str(log))) >= 4 * 300


def test_lockstep_bench_is_the_same_on_any_machine():
    """Virtual time: two runs with a lost stroke give the same series and the same report
    (latency and rate aside), however the machine scheduled them."""
    cfg = load_config(overrides=["faults.torque_drop=[[300,302]]", "faults.air_drop=[[301,303]]"])
    a, b = run_bench(cfg, 500), run_bench(cfg, 500)
    np.testing.assert_array_equal(a.torque, b.torque)
    assert a.air_command is not None and b.air_command is not None
    np.testing.assert_array_equal(a.air_command, b.air_command)
    skip = {"latency", "strokes_per_s", "processes"}
    ja = {k: v for k, v in a.metrics.items() if k not in skip}
    jb = {k: v for k, v in b.metrics.items() if k not in skip}
    assert ja == jb
    assert a.report.modes["OBSERVER_HELD"] > 0  # the pairing deadline path was taken


def test_a_fully_lost_stroke_costs_one_deadline_not_two():
    """Both frames of stroke 300 lost: its command can never be made in time (one miss);
    the next stroke, complete, is closed at the pairing deadline, not a stroke later."""
    cfg = load_config(overrides=["faults.torque_drop=[[300,301]]", "faults.air_drop=[[300,301]]"])
    m = run_bench(cfg, 400).report
    assert m.deadline_misses == 1
    assert m.assembly["missing"] == 1


def test_a_bench_whose_ecu_never_commanded_fails(tmp_path: Path, capfd):
    out = tmp_path / "b.json"
    argv = [
        "bench",
        "--strokes",
        "300",
        "--set",
        "faults.torque_drop=[[0,300]]",
        "--json",
        str(out),
    ]
    assert hil_main(argv) == 1
    assert "never commanded" in capfd.readouterr().err
    m = json.loads(out.read_text())
    assert m["final_mode"] == "NONE" and sum(m["modes"].values()) == 0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_stops_the_bench_and_leaves_nothing(tmp_path: Path, sig: signal.Signals):
    log, out = tmp_path / "run.blf", tmp_path / "run.json"
    hil = Path(sys.executable).parent / "hil"
    p = subprocess.Popen(
        [str(hil), "bench", "--strokes", "2000000", "--log", str(log), "--json", str(out)],
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob(".run.*")) and time.monotonic() < deadline:
        time.sleep(0.05)  # the temporary log exists: the run is under way
    assert list(tmp_path.glob(".run.*"))
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + sig
    assert list(tmp_path.iterdir()) == []  # no log, no JSON, no temporary file
    assert f"stopped by {sig.name}" in err


@needs_netns
def test_sigterm_to_a_three_process_bench_stops_its_children(tmp_path: Path):
    hil = Path(sys.executable).parent / "hil"
    script = (
        "ip link set lo up; ip route add 224.0.0.0/4 dev lo; "
        f"{hil} bench --strokes 1000000 --set bus.interface=udp_multicast "
        f"--set bus.channel=239.74.163.3 --log {tmp_path}/x.blf & B=$!; "
        "for i in $(seq 120); do pgrep -f 'hil plant' >/dev/null && break; sleep 0.5; done; "
        "sleep 1; kill -TERM $B; wait $B; echo status=$?; sleep 2; "
        "pgrep -f '(ecu run|hil tcu|hil plant) --config' || echo children=none"
    )
    r = subprocess.run(["unshare", "-n", "bash", "-c", script], capture_output=True, text=True,
                       timeout=240, check=False)  # fmt: skip
    assert "status=143" in r.stdout, r.stdout + r.stderr
    assert "children=none" in r.stdout, r.stdout
    assert list(tmp_path.iterdir()) == []
