"""The fleet's cluster (issue 22, class 6): workers capped at a documented limit, a stop
signal shuts the cluster down in one line, and the run's scratch directory is its own and
removed (a normal run's too)."""

from __future__ import annotations

import glob
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from ecu.cli import main as ecu_main
from ecu.commandline import max_workers
from ecu.errors import ConfigError
from hil.cli import main as hil_main

DATA = Path(__file__).resolve().parent / "data"
BIN = Path(sys.executable).parent


@pytest.fixture
def no_cluster(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """distributed's LocalCluster replaced by one that only records the workers asked for
    (a missing cap must fail the test, not start 100 000 processes)."""
    import distributed

    asked: list[int] = []

    class RefusedError(Exception):
        pass

    def local_cluster(*args: object, n_workers: int = 0, **kw: object) -> None:
        asked.append(n_workers)
        raise RefusedError(f"asked for {n_workers} workers")

    monkeypatch.setattr(distributed, "LocalCluster", local_cluster)
    return asked


@pytest.mark.parametrize(
    ("main", "argv"),
    [
        (hil_main, ["fleet", str(DATA / "mvem_gearshift.blf"), "--out", "t.parquet"]),
        (ecu_main, ["analyze", "--samples", "10", "--set", "analysis.box.points=2"]),
    ],
    ids=["hil fleet", "ecu analyze"],
)
def test_workers_beyond_the_limit_are_refused(main, argv, no_cluster, tmp_path, capfd):
    limit = max_workers()
    assert 1 <= limit <= 64 and limit <= 4 * (os.cpu_count() or 1)
    for n in (limit + 1, 100_000, -1):
        assert main([*argv, "--workers", str(n)]) == 2
        err = capfd.readouterr().err
        assert err.count("\n") == 1 and f"0 … {limit} worker processes" in err, err
    assert no_cluster == []  # refused before any cluster was asked for
    assert not (tmp_path / "t.parquet").exists()


def test_the_limit_is_in_the_help(capsys):
    for main, cmd in ((hil_main, "fleet"), (ecu_main, "analyze")):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert f"at most 4 per CPU and 64: {max_workers()} here" in text


def test_the_library_refuses_too(no_cluster):
    from hil.fleet import LogRef, load_settings, run_fleet

    with pytest.raises(ConfigError, match="worker processes"):
        run_fleet([LogRef(str(DATA / "mvem_gearshift.blf"))], load_settings(), workers=100_000)
    from ecu.analysis.sampling import sample_study
    from ecu.config import Config

    with pytest.raises(ConfigError, match="worker processes"):
        sample_study(Config(), 10, workers=100_000)
    assert no_cluster == []


def test_a_local_cluster_leaves_no_scratch_space(tmp_path: Path, monkeypatch):
    from hil.fleet.engine import local_cluster

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with local_cluster(1) as client:
        assert client.submit(sum, [1, 2]).result() == 3
        assert glob.glob(str(tmp_path / "**" / "dask-scratch-space"), recursive=True)
    assert list(tmp_path.iterdir()) == []


def _ours(tmp: Path) -> list[int]:
    """Processes whose environment names ``tmp`` as TMPDIR (the command and its workers)."""
    mark = f"TMPDIR={tmp}\0".encode()
    pids = []
    for env in glob.glob("/proc/[0-9]*/environ"):
        try:
            with open(env, "rb") as f:
                if mark in f.read():
                    pids.append(int(env.split("/")[2]))
        except OSError:
            pass
    return pids


@pytest.mark.parametrize(
    ("sig", "group"),
    [(signal.SIGINT, True), (signal.SIGTERM, False)],
    ids=["SIGINT to the process group (Ctrl-C)", "SIGTERM to the command"],
)
def test_a_stop_signal_shuts_the_cluster_down_in_one_line(tmp_path: Path, sig, group):
    for name in ("mvem_gearshift.blf", "dem_nominal_sine.log"):
        shutil.copy(DATA / name, tmp_path / name)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    argv = [str(BIN / "hil"), "fleet", "mvem_gearshift.blf", "dem_nominal_sine.log",
            "--workers", "2", "--out", "t.parquet"]  # fmt: skip
    proc = subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not glob.glob(str(tmp / "**" / "dask-scratch-space" / "worker-*"), recursive=True):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the workers did not start"
            time.sleep(0.05)
        (os.killpg if group else os.kill)(proc.pid, sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + sig, err
    assert len(err.splitlines()) <= 3 and "Traceback" not in err, err
    assert f"stopped by {sig.name}" in err
    for _ in range(40):  # the workers are gone with the command
        if not _ours(tmp):
            break
        time.sleep(0.05)
    assert _ours(tmp) == []
    assert list(tmp.iterdir()) == []  # no dask-scratch-space
    assert not (tmp_path / "t.parquet").exists()
