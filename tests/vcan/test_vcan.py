"""The bench on a real SocketCAN vcan0, and the tools users already have (can-utils,
python-can's logger/player, cantools). Runs inside the test VM (``make test-vcan``).

Each Python process costs seconds to start in the emulated VM, so the runs are few and
short, and timing is reported, never asserted. Readiness is what the nodes say on the bus
(the ECU's announcement, the plant's handshake), not a sleep."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from ecu.bus.codec import DEFAULT_DBC_PATH, FrameCodec
from ecu.node import EcuApplication
from ecu.node.bus import set_receive_buffer
from hil.config import load_config

BIN = Path(sys.executable).parent
VCAN = ["--set", "bus.interface=socketcan", "--set", "bus.channel=vcan0"]
SINE = [
    "--set",
    "scenario.kind=sine",
    "--set",
    "scenario.amplitude=5",
    "--set",
    "scenario.torque=150",
    "--set",
    "scenario.settle_strokes=50",
]
"""The TCU keeps its default lead of 4 strokes: the lockstep plant paces it."""
STROKES = 200


def _wait_for_lines(path: Path, n: int, timeout: float = 60.0) -> int:
    """Wait until the text file ``path`` has ``n`` lines (a recorder caught up); the count."""
    t_end = time.monotonic() + timeout
    lines = 0
    while time.monotonic() < t_end:
        lines = len(path.read_text(errors="replace").splitlines()) if path.exists() else 0
        if lines >= n:
            break
        time.sleep(0.1)
    return lines


def _wait_for_ecu(bus: can.BusABC, timeout: float = 120.0) -> None:
    """Wait for an ``ecu run`` to announce itself on the bus (its ``EcuStatus`` before the
    first crank event: the start-up handshake), so it is listening."""
    codec = FrameCodec()
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        msg = bus.recv(timeout=0.5)
        if msg is not None and codec.decode(msg).name == "EcuStatus":
            return
    raise AssertionError(f"the ECU did not announce itself on vcan0 within {timeout:g} s")


def _wait_for(path: Path, text: str, timeout: float = 60.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(0.2)
    raise AssertionError(f"{text!r} never appeared in {path}")


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    """One lockstep bench on vcan0, recorded by candump -L and by python-can's logger."""
    d = tmp_path_factory.mktemp("lockstep")
    dump = d / "candump.log"
    pylog = d / "can_logger.asc"
    pylog_out = d / "can_logger.out"
    with dump.open("w") as f:
        candump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=f)
    with pylog_out.open("w") as f:
        logger = subprocess.Popen(
            [
                sys.executable,
                "-u",
                "-m",
                "can.logger",
                "-i",
                "socketcan",
                "-c",
                "vcan0",
                "-f",
                str(pylog),
            ],
            stdout=f,
            stderr=subprocess.STDOUT,
        )
    try:
        _wait_for(pylog_out, "Connected to", timeout=120)
        out = d / "bench.json"
        r = subprocess.run(
            [
                str(BIN / "hil"),
                "bench",
                "--strokes",
                str(STROKES),
                *VCAN,
                *SINE,
                "--json",
                str(out),
                "--log",
                str(d / "bench.blf"),
            ],
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        if out.exists():  # candump has every frame the nodes sent (it writes as it reads)
            sent = sum(json.loads(out.read_text())["frames_sent"].values())
            _wait_for_lines(dump, sent, timeout=10)  # (a frame a sender lost never comes)
    finally:
        for p in (candump, logger):
            p.send_signal(2)  # SIGINT: both flush and close their files
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
    assert r.returncode == 0, r.stderr
    print(r.stdout)
    return {
        "metrics": json.loads(out.read_text()),
        "dump": dump,
        "pylog": pylog,
        "blf": d / "bench.blf",
        "dir": d,
    }


def test_bench_runs_as_three_processes_on_vcan0(lockstep):
    m = lockstep["metrics"]
    assert m["interface"] == "socketcan"
    assert set(m["processes"]) == {"ecu", "plant", "tcu"}
    assert len(set(m["processes"].values())) == 3
    assert m["strokes"] == STROKES
    assert m["final_mode"] == "OBSERVER_ACTIVE"
    # every stroke whose torque arrived is answered; in the emulated VM a sender preempted
    # between its two frames can make one stroke incomplete (counted below)
    assert m["frames_sent"]["ThrottleAirCommand"] >= STROKES - 1
    # the ECU asked for 1 MiB and, as root, got it (the kernel reports twice the size)
    assert m["receive_buffer_bytes"] >= 1 << 20
    assert m["requests_missed"] == 0
    # same controller, same plant: equal to the offline simulation within CAN resolution —
    # unless the VM made a stroke incomplete or late, which must then show in the counts
    artefacts = m["assembly"]["incomplete"] + m["deadline_misses"] + m["assembly"]["late"]
    assert m["deviation_bound_valid"] or artefacts > 0
    if artefacts == 0:
        assert m["max_deviation_from_simulate"] <= m["deviation_bound"]


def test_candump_recording_decodes_with_cantools(lockstep):
    r = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(DEFAULT_DBC_PATH)],
        stdin=lockstep["dump"].open(),
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    decoded = r.stdout
    for name in (
        "EngineTorque(",
        "EngineAir(",
        "ThrottleAirCommand(",
        "EcuStatus(",
        "TorqueRequest(",
    ):
        assert name in decoded, name
    assert decoded.count("EngineTorque(") == STROKES
    assert "StrokeIndex: 199" in decoded


def test_python_can_logger_recorded_the_same_frames(lockstep):
    codec = FrameCodec()
    names = [codec.decode(m).name for m in can.LogReader(str(lockstep["pylog"]))]
    sent = lockstep["metrics"]["frames_sent"]
    assert names.count("EngineTorque") >= STROKES - 2
    assert names.count("ThrottleAirCommand") == sent["ThrottleAirCommand"]
    blf = [codec.decode(m).name for m in can.LogReader(str(lockstep["blf"]))]
    assert sorted(blf) == sorted(n for n in names if n)


def _ecu_fed_by(cmd: list[str], d: Path, name: str) -> dict:
    """Start `ecu run`, feed it with ``cmd``, return its summary (and what it received)."""
    out = d / f"{name}.json"
    rx = d / f"{name}-rx.log"
    listen = can.Bus(interface="socketcan", channel="vcan0")  # before the ECU starts
    ecu = subprocess.Popen(
        [
            str(BIN / "ecu"),
            "run",
            *VCAN,
            "--strokes",
            str(STROKES),
            "--idle-timeout",
            "15",
            "--json",
            str(out),
            "--log",
            str(rx),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for_ecu(listen)
    finally:
        listen.shutdown()
    player = subprocess.run(cmd, timeout=300, capture_output=True, text=True, check=False)
    status = ecu.wait(timeout=120)
    summary = json.loads(out.read_text()) if out.exists() else {}
    head = rx.read_text().splitlines()[:12] if rx.exists() else []
    info = (
        f"player status {player.returncode}: {player.stderr[-500:]}\n"
        f"ecu status {status}: {ecu.stderr.read() if ecu.stderr else ''}\n"
        f"summary {summary}\nfirst frames received: {head}"
    )
    print(info)
    assert status == 0 and player.returncode == 0, info
    summary["_info"] = info
    return summary


def _recorded(path: Path) -> dict[str, int]:
    """Frames per message in a recording (a loaded machine can drop a frame at a sender)."""
    codec = FrameCodec()
    counts: dict[str, int] = {}
    for m in can.LogReader(str(path)):
        name = codec.decode(m).name
        counts[name] = counts.get(name, 0) + 1
    return counts


def test_canplayer_replays_a_log_into_a_running_ecu(lockstep):
    # The dump holds the ECU's own frames of the recorded run too; the live ECU ignores
    # those and answers the plant's.
    # -s 1: keep the recorded timing but skip the long gap while the bench's plant started
    # (longer than the ECU's idle timeout in this slow VM).
    s = _ecu_fed_by(
        ["canplayer", "-I", str(lockstep["dump"]), "-s", "1"], lockstep["dir"], "canplayer"
    )
    rec = _recorded(lockstep["dump"])
    assert rec["EngineTorque"] >= STROKES - 2 and rec["EngineAir"] >= STROKES - 2
    # the recorded frames reached the ECU and passed the E2E checks (a loaded VM can make
    # even canplayer drop a frame with "no buffer space": the ECU's supervision counts it),
    # and every stroke was answered
    sup = s["supervision"]
    assert sup["EngineTorque"]["accepted"] >= rec["EngineTorque"] - 2, s["_info"]
    assert sup["EngineAir"]["accepted"] >= rec["EngineAir"] - 2, s["_info"]
    assert s["strokes"] >= STROKES - 1, s["_info"]
    assert s["frames_sent"]["ThrottleAirCommand"] == s["strokes"]
    # (in the emulated VM some air frames still come after the pairing deadline: they are
    # counted late, and the ECU used its own command for that stroke's applied air). Every
    # incomplete stroke is accounted for: by a late frame, or by one the player lost.
    lost = sum(rec[n] - sup[n]["accepted"] for n in ("EngineTorque", "EngineAir"))
    assert s["assembly"]["late"] <= s["assembly"]["incomplete"] <= s["assembly"]["late"] + lost


def test_python_can_player_replays_into_a_running_ecu(lockstep):
    s = _ecu_fed_by(
        [
            sys.executable,
            "-m",
            "can.player",
            "-i",
            "socketcan",
            "-c",
            "vcan0",
            "-s",
            "1",
            str(lockstep["pylog"]),
        ],
        lockstep["dir"],
        "can_player",
    )
    # every recorded frame arrived and passed the E2E checks ...
    rec = _recorded(lockstep["pylog"])
    sup = s["supervision"]
    assert sup["EngineTorque"]["accepted"] >= rec["EngineTorque"] - 2, s["_info"]
    assert sup["EngineAir"]["accepted"] >= rec["EngineAir"] - 2, s["_info"]
    # ... and the ECU answered every stroke it could pair (a frame later than the pairing
    # deadline is counted late, and a first stroke without its air cannot start the ECU)
    late = s["assembly"]["late"]
    assert s["strokes"] >= STROKES - 1 - late, s["_info"]
    assert s["frames_sent"]["ThrottleAirCommand"] == s["strokes"]
    assert s["final_mode"] == "OBSERVER_ACTIVE"


def test_realtime_bench_at_1500_rpm_reports_deadline_misses(tmp_path: Path):
    out = tmp_path / "rt.json"
    r = subprocess.run(
        [
            str(BIN / "hil"),
            "bench",
            "--strokes",
            "150",
            *VCAN,
            *SINE,
            "--set",
            "plant.pacing=realtime",
            "--set",
            "plant.rpm=1500",
            "--set",
            "tcu.lead_strokes=30",  # real time cannot wait for the TCU: a wide margin
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    print(r.stdout)
    m = json.loads(out.read_text())
    assert m["pacing"] == "realtime" and m["strokes"] == 150
    # 20 ms per stroke: the run is paced, not faster than the crank
    assert m["strokes_per_s"] <= 1.2 * 50.0
    # the VM is not real time: misses are counted and reported, not forbidden
    assert 0 <= m["deadline_misses"] <= 150
    # every command the plant got was on time or counted late; none vanished unnoticed
    got = m["frames_received"]["plant"].get("ThrottleAirCommand", 0)
    assert got + m["deadline_misses"] >= 150 - 1
    assert m["final_mode"] in {"OBSERVER_ACTIVE", "OBSERVER_HELD", "FEEDFORWARD_ONLY"}


def test_a_slow_receiver_drops_frames_and_the_supervisor_sees_it():
    """Bursts of 100 strokes on vcan0; two receivers read only between bursts, one with a
    tiny socket buffer, one with the ECU's. The small one loses frames within each burst;
    the alive counters and stroke indices of the next burst show the loss."""
    codec = FrameCodec()
    tx = can.Bus(interface="socketcan", channel="vcan0")
    small = can.Bus(interface="socketcan", channel="vcan0")
    big = can.Bus(interface="socketcan", channel="vcan0")
    small.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    granted = set_receive_buffer(big, 1 << 20)
    apps = {
        "small": EcuApplication(load_config(), FrameCodec()),
        "big": EcuApplication(load_config(), FrameCodec()),
    }
    got = {"small": 0, "big": 0}
    bursts, per_burst = 4, 100
    try:
        for b in range(bursts):
            for k in range(b * per_burst, (b + 1) * per_burst):
                tx.send(
                    codec.encode(
                        "EngineTorque", {"StrokeIndex": k, "IndicatedTorque": 100.0, "Cylinder": 1}
                    )
                )
                tx.send(
                    codec.encode(
                        "EngineAir",
                        {"StrokeIndex": k, "ThrottleAirMass": 262.0, "EngineSpeed": 1500.0},
                    )
                )
            time.sleep(0.3)  # the receivers are busy elsewhere
            for name, bus in (("small", small), ("big", big)):
                while (msg := bus.recv(timeout=0.1)) is not None:
                    got[name] += 1
                    apps[name].on_message(msg, 0)
    finally:
        for bus in (tx, small, big):
            bus.shutdown()
    n = 2 * bursts * per_burst
    s_small, s_big = apps["small"].report().to_json(), apps["big"].report().to_json()
    print(
        f"receive buffer granted {granted} B; small buffer got {got['small']} of {n}, "
        f"ECU buffer {got['big']}; small: {s_small['supervision']['EngineTorque']}, "
        f"{s_small['assembly']}"
    )
    assert granted is not None and granted >= 1 << 20
    assert got["big"] == n
    assert s_big["supervision"]["EngineTorque"]["lost"] == 0
    assert s_big["assembly"]["missing"] == 0 and s_big["assembly"]["resyncs"] == 0
    assert got["small"] < n
    seen = s_small["supervision"]["EngineTorque"]
    # each burst after the first starts with a counter jump and a stroke jump
    assert seen["lost"] + seen["out_of_sequence"] >= bursts - 1
    assert s_small["assembly"]["missing"] + s_small["assembly"]["resyncs"] >= bursts - 1


def test_ecu_run_on_a_foreign_matrix_on_vcan0(tmp_path: Path):
    """``ecu run --dbc --mapping`` as its own process on vcan0: a Motorola DBC without E2E,
    the bench side (DEM plant and gearbox on the user's frames) in this process."""
    from tests.test_foreign_matrix import DBC, MAPPING, bench_side

    dbc, mapping = tmp_path / "bench.dbc", tmp_path / "bench.toml"
    dbc.write_text(DBC)
    mapping.write_text(MAPPING)
    out = tmp_path / "ecu.json"
    strokes = 200
    ecu = subprocess.Popen(
        [str(BIN / "ecu"), "run", "--dbc", str(dbc), "--mapping", str(mapping), *VCAN,
         "--strokes", str(strokes), "--idle-timeout", "60", "--json", str(out)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert ecu.stdout is not None and ecu.stdout.readline().strip() == "ready"
    log: dict[str, list[float]] = {"torque": [], "request": [], "target": []}
    bus = can.Bus(interface="socketcan", channel="vcan0")
    try:
        bench_side(dbc, bus, strokes, log)
    finally:
        ecu.wait(timeout=120)
    assert ecu.returncode == 0
    r = json.loads(out.read_text())
    print(f"foreign matrix on vcan0: {r['strokes']} strokes, modes {r['modes']}")
    assert r["strokes"] == strokes and r["final_mode"] == "OBSERVER_ACTIVE"
    assert len(log["target"]) >= strokes - 1
    assert log["target"] == [(k + 1) % 256 for k in range(len(log["target"]))]


def test_faults_across_processes_on_vcan0(tmp_path: Path):
    """drop, corrupt-crc and silence injected by the plant and TCU processes on vcan0, and
    the ECU process restarted (warm, from its keep-alive file) after stroke 169."""
    out = tmp_path / "bench.json"
    r = subprocess.run(
        [str(BIN / "hil"), "bench", "--strokes", str(STROKES), *VCAN, *SINE,
         "--fault", "drop:torque@60+3", "--fault", "corrupt-crc:air@100+4",
         "--fault", "silence:request@140+8", "--fault", "ecu-restart:ecu@170+3",
         "--json", str(out)],
        capture_output=True, text=True, timeout=900, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    m = json.loads(out.read_text())
    print(f"faults on vcan0: detected {m['faults']['detected']}, modes {m['modes']}")
    assert m["supervision"]["EngineAir"]["crc_errors"] == 4
    assert m["assembly"]["incomplete"] >= 3
    assert m["supervision"]["TorqueRequest"]["timeouts"] >= 1
    assert m["final_mode"] == "OBSERVER_ACTIVE"
    assert m["faults"]["injected"] == {"drop": 3, "corrupt-crc": 4, "silence": 8, "ecu-restart": 3}
    assert m["ecu_restarts"] == [{"window": [170, 173], "warm": True, "keep_alive": "restored",
                                  "first_stroke": 173}]  # fmt: skip
    assert m["commands_out_of_limits"] == 0 and m["unhandled_exceptions"] == 0
