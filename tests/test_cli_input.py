"""What the command lines take (issue 22, class 9's command-line items and class 6's FIFO):
every number a finite one in its range, input files regular files, fault windows bounded
with the right culprit named, a stop signal one line from the first instant, and a compiled
module cut short imported as Python instead of crashing."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ecu.cli import main as ecu_main
from ecu.errors import ConfigError
from hil.cli import main as hil_main

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
BIN = Path(sys.executable).parent
LOG = str(DATA / "mvem_gearshift.blf")

BAD_NUMBERS = [
    (hil_main, ["monitor", "--duration", "0.2", "--refresh"], ["0", "-1", "nan", "inf"]),
    (hil_main, ["monitor", "--refresh", "4", "--duration"], ["0", "-1", "nan", "inf"]),
    (ecu_main, ["identify", "x.parquet", "--json", "o.json", "--torque-resolution"],
     ["-1", "inf", "nan"]),
    (ecu_main, ["identify", "x.parquet", "--json", "o.json", "--torque-scale"], ["inf", "nan"]),
    (ecu_main, ["analyze", "--widen"], ["0", "-2", "nan"]),
    (ecu_main, ["analyze", "--samples", "10", "--seed"], ["-1"]),
    (hil_main, ["replay", LOG, "--to-bus", "--speed"], ["0", "nan", "-1"]),
    (hil_main, ["replay", LOG, "--tolerance"], ["-1", "nan"]),
    (hil_main, ["replay", LOG, "--intervention", "x", "--intervention-scale"], ["0", "inf"]),
    (hil_main, ["replay", LOG, "--takeover"], ["-5", "0"]),
    (hil_main, ["plant", "--start-timeout"], ["nan", "-1"]),
    (hil_main, ["tcu", "--idle-timeout"], ["-1", "nan"]),
    (hil_main, ["bench", "--seed"], ["-1"]),
    (hil_main, ["bench", "-b"], ["-500000", "0"]),
    (hil_main, ["fleet", LOG, "--out", "t.parquet", "--identify", "--bootstrap"], ["-1"]),
]  # fmt: skip


@pytest.mark.parametrize(
    ("main", "argv", "value"),
    [(m, a, v) for m, a, values in BAD_NUMBERS for v in values],
    ids=lambda x: " ".join(x[-2:]) if isinstance(x, list) else str(x) if isinstance(x, str) else "",
)
def test_a_number_out_of_its_range_is_one_line(main, argv, value, tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main([*argv, value])
    assert exc.value.code == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and f"argument {argv[-1]}" in err, err
    assert list(tmp_path.iterdir()) == []


def test_numbers_in_range_still_parse(capsys):
    from ecu.commandline import finite_float, non_negative_float, positive_float

    assert positive_float("2.5") == 2.5 and non_negative_float("0") == 0.0
    assert finite_float("-1e3") == -1000.0
    assert hil_main(["monitor", "--log", LOG, "--refresh", "2"]) == 0


def test_the_library_refuses_the_monitor_s_absurd_rates():
    from ecu.monitor import BusMonitor, LiveDashboard
    from hil.monitor import watch

    for hz in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="refresh rate"):
            LiveDashboard(BusMonitor(), refresh_hz=hz)
    for s in (0.0, -1.0, math.nan):
        with pytest.raises(ConfigError, match="duration"):
            watch(None, BusMonitor(), duration_s=s)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("spec", "culprit"),
    [
        ("drop:torque@99999999999999999999+1", "the start stroke"),
        ("drop:torque@10000000+1", "the start stroke"),
        ("drop:torque@100+99999999999999999999", "the window must be 1 … 9999900"),
        ("drop:torque@9999999+2", "the window must be 1 … 1 strokes"),
        ("drop:torque@100+0", "the window"),
        ("plant-restart=99999999999999999999:plant@100+1", "stroke-index jump"),
    ],
)
def test_a_fault_window_out_of_range_blames_its_culprit(spec, culprit, capfd):
    from hil.faults import parse_fault

    with pytest.raises(ConfigError) as exc:
        parse_fault(spec)
    assert culprit in str(exc.value)
    assert parse_fault("drop:torque@9999999+1").end == 10_000_000
    assert hil_main(["bench", "--fault", spec]) == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and culprit in err


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    p = tmp_path / "pipe.blf"
    os.mkfifo(p)
    return p


@pytest.mark.parametrize(
    ("main", "argv"),
    [
        (hil_main, ["replay", "{}"]),
        (hil_main, ["import", "{}", "--out", "o.parquet"]),
        (hil_main, ["monitor", "--log", "{}"]),
        (hil_main, ["fleet", "{}", "--out", "o.parquet"]),
        (ecu_main, ["identify", "{}", "--json", "o.json"]),
        (ecu_main, ["run", "--dbc", "{}", "--mapping", "m.toml"]),
        (ecu_main, ["analyze", "--box", "{}"]),
    ],
    ids=lambda x: " ".join(x[:2]) if isinstance(x, list) else "",
)
def test_a_pipe_named_as_an_input_file_is_not_a_regular_file(main, argv, fifo, capfd):
    """Named where a log, a DBC or a JSON is read (the readers seek in them): one line, it
    is not a regular file — not "does not exist", and no hang on opening it."""
    assert main([a.format(fifo) for a in argv]) == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "is not a regular file" in err, err
    if argv[0] == "fleet":
        return  # (a directory is searched for logs)
    d = fifo.parent / "dir.blf"
    d.mkdir()
    assert main([a.format(d) for a in argv]) == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and ("is a directory" in err or "not a regular" in err), err


def test_a_configuration_through_a_pipe_is_read(tmp_path: Path, capsys):
    """--config <(…) is read, as a shell's process substitution means."""
    pipe = tmp_path / "cfg.toml"
    os.mkfifo(pipe)

    def feed() -> None:
        with open(pipe, "w") as f:
            f.write("[nominal]\nK = 0.45\n")

    writer = threading.Thread(target=feed)
    writer.start()
    try:
        assert hil_main(["simulate", "--config", str(pipe), "--print-config"]) == 0
    finally:
        writer.join(timeout=5)
    assert "K = 0.45" in capsys.readouterr().out


def _mapped(pid: int, name: str) -> bool:
    try:
        with open(f"/proc/{pid}/maps") as f:
            return name in f.read()
    except OSError:
        return False


@pytest.mark.parametrize("tool", ["hil", "ecu"])
def test_a_stop_signal_while_the_command_starts_is_one_line(tool: str, tmp_path: Path):
    """SIGINT while the command is still importing numpy and the configuration models (the
    first second): one line and status 130, no KeyboardInterrupt traceback."""
    argv = {"hil": ["simulate", "--strokes", "100000"], "ecu": ["analyze"]}[tool]
    proc = subprocess.Popen([str(BIN / tool), *argv, "--json", str(tmp_path / "o.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not _mapped(proc.pid, "_multiarray_umath"):  # numpy is being imported
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.002)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert err == f"{tool}: stopped by SIGINT\n", err
    assert list(tmp_path.iterdir()) == []
