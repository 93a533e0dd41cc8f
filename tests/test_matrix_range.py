"""A CAN matrix narrower than what the ECU may send is refused at start, in one line: the
codec would clamp the command (250 mg → 5 mg on a [0, 5] mg signal) without a word."""

from __future__ import annotations

import re
import threading
from pathlib import Path

import can
import pytest

from ecu.bus import codec as codec_module
from ecu.bus.codec import FrameCodec
from ecu.bus.frames import DEFAULT_DBC_PATH
from ecu.bus.matrix import MappedCodec, load_matrix_mapping
from ecu.bus.ranges import check_sent_ranges, sent_signals
from ecu.cli import main as ecu_main
from ecu.config import load_config
from ecu.errors import ConfigError
from ecu.node import EcuApplication
from hil.cli import main as hil_main
from hil.config import load_config as load_hil

DBC = """VERSION ""
NS_ :
BS_:
BU_: BENCH ECU
BO_ 512 Analyser: 8 BENCH
 SG_ Torque : 7|16@0+ (0.1,-500) [-500|1500] "Nm" ECU
BO_ 513 EngineData: 8 BENCH
 SG_ AirCharge : 7|16@0+ (0.05,0) [0|2000] "mg" ECU
BO_ 528 BenchCommand: 8 ECU
 SG_ AirCommand : 7|16@0+ ({scale},0) [0|{top}] "{unit}" BENCH
 SG_ Mode : 23|8@0+ (1,0) [0|{mode_top}] "" BENCH
"""

MAPPING = """
[torque]
source = "Analyser.Torque"
[air]
source = "EngineData.AirCharge"
[command]
source = "BenchCommand.AirCommand"
mode = "BenchCommand.Mode"
factor = {factor}
"""


def _matrix(
    tmp_path: Path,
    *,
    top: str = "2000",
    scale: str = "0.05",
    unit: str = "mg",
    mode_top: str = "3",
    factor: str = "1.0",
) -> tuple[Path, Path]:
    dbc = tmp_path / "user.dbc"
    dbc.write_text(DBC.format(top=top, scale=scale, unit=unit, mode_top=mode_top))
    mapping = tmp_path / "user.toml"
    mapping.write_text(MAPPING.format(factor=factor))
    return dbc, mapping


def _codec(dbc: Path, mapping: Path) -> MappedCodec:
    return MappedCodec(dbc, load_matrix_mapping(mapping))


def test_a_command_signal_narrower_than_the_actuator_range_is_refused(tmp_path: Path) -> None:
    cfg = load_config()
    with pytest.raises(ConfigError) as exc:
        check_sent_ranges(_codec(*_matrix(tmp_path, top="5")), cfg)
    line = str(exc.value)
    assert "\n" not in line
    assert "BenchCommand.AirCommand carries [0, 5] mg in user.dbc" in line
    assert "[20, 900] mg (actuator.air_min_mg … actuator.air_max_mg)" in line
    # narrowing the configuration instead is the other way out
    narrow = load_config(overrides=["actuator.air_min_mg=0", "actuator.air_max_mg=5",
                                    "actuator.limp_air_mg=5"])  # fmt: skip
    check_sent_ranges(_codec(*_matrix(tmp_path, top="5")), narrow)
    check_sent_ranges(_codec(*_matrix(tmp_path)), cfg)  # [0, 2000] mg carries it


def test_the_mapping_factor_and_the_raw_integers_count(tmp_path: Path) -> None:
    cfg = load_config()
    # a command in grams (factor 1000 mg per signal unit): [0, 1] g carries [20, 900] mg
    check_sent_ranges(_codec(*_matrix(tmp_path, top="1", scale="0.0001", factor="1000")), cfg)
    with pytest.raises(ConfigError, match=r"carries \[0, 500\] mg"):
        check_sent_ranges(_codec(*_matrix(tmp_path, top="1", scale="0.0001", factor="500")), cfg)
    # a DBC maximum the signal's 16 raw bits cannot reach: the packer clamps at 65.535 mg
    with pytest.raises(ConfigError, match=r"carries \[0, 65\.535\] mg"):
        check_sent_ranges(_codec(*_matrix(tmp_path, scale="0.001")), cfg)


def test_a_mode_signal_that_cannot_hold_every_mode_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"BenchCommand\.Mode carries \[0, 1\].*ECU's modes"):
        check_sent_ranges(_codec(*_matrix(tmp_path, mode_top="1")), load_config())


def test_every_ecu_built_on_a_narrow_matrix_refuses_it(tmp_path: Path) -> None:
    """The root: the ECU application built on the codec, whoever builds it."""
    codec = _codec(*_matrix(tmp_path, top="5"))
    with pytest.raises(ConfigError, match=r"AirCommand carries \[0, 5\] mg"):
        EcuApplication(load_config(), codec)


def _chatter(channel: str, stop: threading.Event) -> None:
    """A frame now and then on the channel: an ECU that started anyway stops at its idle
    timeout (the test fails, it does not hang)."""
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        for _ in range(40):
            if stop.wait(0.05):
                break
            bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    finally:
        bus.shutdown()


def test_ecu_run_refuses_a_narrow_matrix_in_one_line(tmp_path: Path, capfd) -> None:
    dbc, mapping = _matrix(tmp_path, top="5")
    out = tmp_path / "ecu.json"
    channel = "narrow-matrix-test"
    argv = ["run", "--dbc", str(dbc), "--mapping", str(mapping), "--strokes", "10"]
    argv += ["--idle-timeout", "1", "--json", str(out), "--set", f"bus.channel={channel}"]
    stop = threading.Event()
    chatter = threading.Thread(target=_chatter, args=(channel, stop))
    chatter.start()
    try:
        status = ecu_main(argv)
    finally:
        stop.set()
        chatter.join(timeout=10)
    assert status == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(r"AirCommand carries \[0, 5\] mg.*\[20, 900\] mg", err[0])
    assert not out.exists()


def test_the_shipped_matrix_carries_the_default_configuration() -> None:
    for overrides in ([], ["spark.enabled=true"]):
        signals = sent_signals(FrameCodec(), load_config(overrides=overrides))
        assert all(s.fits() for s in signals)
    names = {s.name for s in signals}
    assert {"ThrottleAirCommand.AirMassCommand", "IgnitionCommand.SparkEfficiency"} <= names
    air = next(s for s in signals if s.name == "ThrottleAirCommand.AirMassCommand")
    assert air.carried == (0.0, 1000.0) and air.sent == (20.0, 900.0)


def _narrowed_engine_dbc(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_DBC_PATH.read_text()
    assert text.count(old) == 1
    path = tmp_path / "engine.dbc"
    path.write_text(text.replace(old, new))
    return path


def test_the_bench_refuses_a_configuration_its_matrix_cannot_carry(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd
) -> None:
    air = _narrowed_engine_dbc(
        tmp_path, '(0.02,0) [0|1000] "mg" PLANT', '(0.02,0) [0|500] "mg" PLANT'
    )
    monkeypatch.setattr(codec_module, "DEFAULT_DBC_PATH", air)
    js = tmp_path / "bench.json"
    assert hil_main(["bench", "--strokes", "300", "--json", str(js)]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ThrottleAirCommand.AirMassCommand carries [0, 500] mg" in err[0]
    assert not js.exists()


def test_the_spark_efficiency_range_is_checked_with_the_ignition_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from hil.bench import check_bench_config

    eta = _narrowed_engine_dbc(tmp_path, "(0.0001,0) [0.1|1]", "(0.0001,0) [0.8|1]")
    monkeypatch.setattr(codec_module, "DEFAULT_DBC_PATH", eta)
    check_bench_config(load_hil())  # the air path alone sends no spark efficiency
    with pytest.raises(ConfigError, match=r"SparkEfficiency carries \[0\.8, 1\].*\[0\.6, 1\]"):
        check_bench_config(load_hil(overrides=["spark.enabled=true"]))


@pytest.mark.parametrize(
    ("factor", "match"),
    [('"2"', "valid number"), ("true", "valid number"), ("0", "must not be 0"),
     ("0.0", "must not be 0"), ("inf", "finite number"), ("nan", "finite number")],
)  # fmt: skip
def test_the_mapping_is_strict(tmp_path: Path, factor: str, match: str) -> None:
    """A string or a boolean is not a factor; a command factor of 0 would divide by zero in
    the packer, inside the loop."""
    _, mapping = _matrix(tmp_path, factor=factor)
    with pytest.raises(ConfigError, match=rf"command\.factor: .*{match}"):
        load_matrix_mapping(mapping)
