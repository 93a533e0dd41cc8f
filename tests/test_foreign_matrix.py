"""The ECU on someone else's CAN matrix: a DBC written for the test in Motorola byte order,
without E2E, without a stroke index in the air frame and without a request target;
``ecu run --dbc --mapping`` on python-can's virtual bus against a DEM plant."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from ecu.bus.frames import ThrottleAirCommand
from ecu.bus.matrix import MappedCodec, load_matrix_mapping
from ecu.cli import main as ecu_main
from ecu.errors import ConfigError
from hil.config import load_config
from hil.plants import DemPlant

DBC = """VERSION ""
NS_ :
BS_:
BU_: BENCH ECU GBX
BO_ 512 CombustionAnalyser: 8 BENCH
 SG_ CycleCounter : 7|8@0+ (1,0) [0|255] "" ECU
 SG_ IndicatedTorque : 15|16@0+ (0.1,-500) [-500|1500] "Nm" ECU
 SG_ Status : 31|8@0+ (1,0) [0|3] "" ECU
BO_ 513 EngineData: 8 BENCH
 SG_ AirCharge : 7|16@0+ (0.05,0) [0|2000] "mg" ECU
 SG_ Rpm : 23|16@0+ (0.5,0) [0|10000] "rpm" ECU
BO_ 528 BenchCommand: 8 ECU
 SG_ TargetStroke : 7|8@0+ (1,0) [0|255] "" BENCH
 SG_ AirCommand : 15|16@0+ (0.05,0) [0|2000] "mg" BENCH
 SG_ Mode : 31|8@0+ (1,0) [0|3] "" BENCH
BO_ 544 Gearbox: 8 GBX
 SG_ TorqueRequest : 7|16@0+ (0.1,-500) [-500|1500] "Nm" ECU
"""

MAPPING = """
[torque]
source = "CombustionAnalyser.IndicatedTorque"
stroke = "CombustionAnalyser.CycleCounter"
[air]
source = "EngineData.AirCharge"
[speed]
source = "EngineData.Rpm"
[request]
source = "Gearbox.TorqueRequest"
[command]
source = "BenchCommand.AirCommand"
target = "BenchCommand.TargetStroke"
mode = "BenchCommand.Mode"
"""


@pytest.fixture()
def matrix(tmp_path: Path) -> tuple[Path, Path]:
    dbc = tmp_path / "bench.dbc"
    dbc.write_text(DBC)
    mapping = tmp_path / "bench.toml"
    mapping.write_text(MAPPING)
    return dbc, mapping


def test_mapped_codec_decodes_motorola_without_e2e(matrix):
    dbc, mapping = matrix
    codec = MappedCodec(dbc, load_matrix_mapping(mapping))
    db = cantools.database.load_file(str(dbc))
    m = db.get_message_by_name("CombustionAnalyser")
    data = m.encode({"CycleCounter": 200, "IndicatedTorque": 123.4, "Status": 1})
    assert data[0] == 200 and data[1:3] == (6234).to_bytes(2, "big")  # Motorola: MSB first
    msg = can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=data)
    (frame,) = codec.decode_inputs(msg)
    assert frame.ok and not frame.protected and frame.counter is None
    assert frame.value is not None and frame.value.torque_nm == pytest.approx(123.4)
    cmd = codec.pack(ThrottleAirCommand(300, 250.0, 1))
    assert cmd is not None
    back = db.decode_message(cmd.arbitration_id, cmd.data)
    assert back["TargetStroke"] == 300 % 256 and back["AirCommand"] == pytest.approx(250.0)


def test_a_mapping_naming_what_the_dbc_lacks_is_one_line(matrix, tmp_path: Path):
    dbc, _ = matrix
    bad = tmp_path / "bad.toml"
    bad.write_text(MAPPING.replace("EngineData.AirCharge", "EngineData.Charge"))
    with pytest.raises(ConfigError, match=r"has no signal 'Charge'.*AirCharge"):
        MappedCodec(dbc, load_matrix_mapping(bad))
    bad.write_text(MAPPING.replace("EngineData.AirCharge", "Nope.AirCharge"))
    with pytest.raises(ConfigError, match="message 'Nope' is not in"):
        MappedCodec(dbc, load_matrix_mapping(bad))
    bad.write_text(MAPPING.replace('source = "EngineData.AirCharge"', 'source = "AirCharge"'))
    with pytest.raises(ConfigError, match=r"Message\.Signal"):
        load_matrix_mapping(bad)


def bench_side(
    dbc: Path, bus: can.BusABC, strokes: int, log: dict[str, list[float]], *, peers: int = 0
) -> None:
    """The test bench on the user's matrix: a DEM plant, a gearbox asking for torque.

    ``peers``: on the virtual bus, wait until that many other nodes have opened the channel
    (nothing sent before is received)."""
    db = cantools.database.load_file(str(dbc))
    ca, ed, cmd, gbx = (
        db.get_message_by_name(n)
        for n in ("CombustionAnalyser", "EngineData", "BenchCommand", "Gearbox")
    )
    cfg = load_config(overrides=["plant.K=0.5", "plant.eta=0.4"])  # the nominal engine
    plant = DemPlant(cfg.plant.dem(), rpm=1500.0)
    air = plant.steady_air_for_torque(100.0)
    plant.reset_steady(air)
    if peers:
        from can.interfaces.virtual import channels

        channel = getattr(bus, "channel_id", None)
        t_end = time.monotonic() + 30.0
        while len(channels.get(channel, [])) < 1 + peers and time.monotonic() < t_end:
            time.sleep(0.01)
    try:
        for k in range(strokes):
            request = 100.0 if k < 150 else 130.0
            bus.send(can.Message(arbitration_id=gbx.frame_id, is_extended_id=False,
                                 data=gbx.encode({"TorqueRequest": request})))  # fmt: skip
            s = plant.step(air)
            log["torque"].append(s.torque)
            log["request"].append(request)
            ca_data = ca.encode({"CycleCounter": k % 256, "IndicatedTorque": s.torque, "Status": 0})
            ed_data = ed.encode({"AirCharge": s.air, "Rpm": s.rpm})
            for m, d in ((ca, ca_data), (ed, ed_data)):
                bus.send(can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=d))
            t_wait = time.monotonic() + 2.0  # lockstep: the command for the next stroke
            while time.monotonic() < t_wait:
                msg = bus.recv(timeout=0.05)
                if msg is not None and msg.arbitration_id == cmd.frame_id:
                    got = cmd.decode(msg.data)
                    log["target"].append(got["TargetStroke"])
                    air = float(got["AirCommand"])
                    break
    finally:
        bus.shutdown()


def test_ecu_run_on_a_foreign_matrix(matrix, tmp_path: Path):
    dbc, mapping = matrix
    channel = "foreign-matrix-test"
    strokes = 400
    log: dict[str, list[float]] = {"torque": [], "request": [], "target": []}
    bus = can.Bus(interface="virtual", channel=channel)
    bench = threading.Thread(target=bench_side, args=(dbc, bus, strokes, log), kwargs={"peers": 1})
    bench.start()
    out = tmp_path / "ecu.json"
    try:
        status = ecu_main(
            ["run", "--dbc", str(dbc), "--mapping", str(mapping), "--strokes", str(strokes),
             "--idle-timeout", "5", "--json", str(out), "--set", f"bus.channel={channel}"]
        )  # fmt: skip
    finally:
        bench.join(timeout=60)
    assert status == 0
    r = json.loads(out.read_text())
    assert r["strokes"] == strokes and r["final_mode"] == "OBSERVER_ACTIVE"
    assert r["modes"]["LIMP"] == 0
    assert r["supervision"]["EngineTorque"]["accepted"] == strokes
    # every command answers the stroke it was asked for (8-bit target, k + 1)
    assert log["target"] == [(k + 1) % 256 for k in range(len(log["target"]))]
    assert len(log["target"]) >= strokes - 1
    # the loop tracks the request on the nominal plant: the step to 130 N·m is reached
    y = np.asarray(log["torque"])
    assert abs(y[-50:].mean() - 130.0) < 0.5
    assert abs(y[100:150].mean() - 100.0) < 0.5


def test_ecu_run_refuses_half_a_matrix(matrix, capfd):
    dbc, _ = matrix
    assert ecu_main(["run", "--dbc", str(dbc), "--strokes", "1"]) == 2
    assert "--dbc and --mapping go together" in capfd.readouterr().err
