"""``hil bench`` on bad input: a log it cannot write (a full disk) and a run too short to be
evaluated end in one line and status 2, and leave nothing behind."""

from __future__ import annotations

import contextlib
import errno
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from ecu.errors import ConfigError
from ecu.node.recorder import FrameRecorder
from hil.bench import run_bench
from hil.cli import main as hil_main
from hil.config import load_config
from hil.simulation import simulate

FULL = OSError(errno.ENOSPC, "No space left on device")


def _one_line(capfd: pytest.CaptureFixture[str]) -> str:
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("where", ["write", "stop"])
def test_a_log_the_disk_cannot_take_is_one_line_and_nothing_is_left(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd, where: str
) -> None:
    """The writer fails while frames come in (a container flushed) or when the file is
    finished (the last container and the header)."""
    frames = {"n": 0}
    write, stop = can.BLFWriter.on_message_received, can.BLFWriter.stop

    def full_write(self: can.BLFWriter, msg: can.Message) -> None:
        frames["n"] += 1
        if frames["n"] > 500:
            raise FULL
        write(self, msg)

    def full_stop(self: can.BLFWriter) -> None:
        with contextlib.suppress(OSError, ValueError):
            stop(self)
        raise FULL

    if where == "write":
        monkeypatch.setattr(can.BLFWriter, "on_message_received", full_write)
    else:
        monkeypatch.setattr(can.BLFWriter, "stop", full_stop)
    log, js = tmp_path / "x.blf", tmp_path / "x.json"
    assert hil_main(["bench", "--strokes", "400", "--log", str(log), "--json", str(js)]) == 2
    line = _one_line(capfd)
    assert f"cannot write the log {str(log)!r}: No space left on device" in line
    assert list(tmp_path.iterdir()) == []  # no log, no partial or temporary file, no JSON


def test_the_recorder_never_raises_where_the_frame_is_handed_over(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A node keeps running on a full disk; the failure is said when the log is closed."""
    rec = FrameRecorder(tmp_path / "n.asc")

    def full(self: object, msg: can.Message) -> None:
        raise FULL

    monkeypatch.setattr(can.ASCWriter, "on_message_received", full)
    rec(can.Message(arbitration_id=1, data=b"\x01"))
    assert rec.failed and list(tmp_path.iterdir()) == []  # removed at once
    rec(can.Message(arbitration_id=1, data=b"\x01"))  # nothing more is tried
    rec.close(False)  # another error in flight: quiet
    with pytest.raises(OSError, match="No space left on device; nothing written"):
        rec.close(True)


@contextlib.contextmanager
def _tiny_disk(path: Path) -> Iterator[Path]:
    path.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(path)],
                          capture_output=True, check=False)  # fmt: skip
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)  # -l: also while a file is open


def test_a_real_full_disk(tmp_path: Path, capfd) -> None:
    with _tiny_disk(tmp_path / "full") as full:
        assert hil_main(["bench", "--strokes", "3000", "--log", str(full / "x.blf")]) == 2
        assert "No space left on device; nothing written" in _one_line(capfd)
        assert list(full.iterdir()) == []


def test_a_bench_as_short_as_the_settling_is_refused_as_simulate_refuses_it(
    tmp_path: Path, capfd
) -> None:
    js = tmp_path / "b.json"
    assert hil_main(["bench", "--strokes", "200", "--json", str(js)]) == 2
    bench = _one_line(capfd)
    assert hil_main(["simulate", "--strokes", "200"]) == 2
    assert bench == _one_line(capfd)  # the same check, the same line
    assert "--strokes 200 must exceed scenario.settle_strokes = 200" in bench
    assert not js.exists()
    cfg = load_config(overrides=["scenario.settle_strokes=50"])
    for run in (run_bench, simulate):
        with pytest.raises(ConfigError, match="--strokes 50 must exceed"):
            run(cfg, 50)
    assert run_bench(cfg, 51).report.strokes == 51  # one stroke to evaluate
