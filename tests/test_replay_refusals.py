"""``hil replay``: a result all invalid is refused (one line, status 2, nothing written), a
partly invalid one counts its strokes, a takeover without a recorded air before it is one
line without a numpy warning, and a stop signal after the last stroke leaves a whole
result."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest

from ecu.segments import segments_of
from hil import replay as rp
from hil.bench import run_bench
from hil.cli import main as hil_main
from hil.config import load_config
from tests.test_identify import _log_file

ROOT = Path(__file__).resolve().parents[1]
N = 600


def _steps() -> tuple[np.ndarray, np.ndarray]:
    """Air steps and the torque of the default nominal model's gain."""
    u = 250.0 + 50.0 * np.sign(np.sin(np.arange(N) / 20.0))
    return u, 0.35 * 44.0 / (np.pi * 14.7) * u


def _series(air: np.ndarray, torque: np.ndarray) -> rp.StrokeSeries:
    valid = np.isfinite(air) & np.isfinite(torque)
    return rp.StrokeSeries(
        k=np.arange(air.size),
        torque=torque,
        air=air,
        rpm=np.full(air.size, 1500.0),
        frames_rejected=0,
        supervision={},
        assembly={},
        t_s=np.arange(air.size) * 0.02,
        segment=segments_of(valid),
        valid=valid,
    )


def _observe(air: np.ndarray, torque: np.ndarray) -> rp.ObserverReplay:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy warning on the way
        return rp.observe_log(load_config(), _series(air, torque))


@pytest.mark.parametrize(
    ("air_scale", "torque", "needle"),
    [
        (1e300, None, "its rms overflows"),  # every value finite, every figure not
        (1.0, 1e308, "no stroke gives a finite disturbance estimate"),
    ],
)
def test_a_replay_whose_figures_are_not_numbers_is_refused(air_scale, torque, needle):
    u, y = _steps()
    y = y * air_scale if torque is None else np.full(N, torque)
    with pytest.raises(rp.ReplayError, match=needle) as exc:
        _observe(u * air_scale, y)
    assert "\n" not in str(exc.value) and "at stroke" in str(exc.value)


def test_a_spike_is_named_with_its_stroke():
    u, y = _steps()
    u[300] = 1e308
    with pytest.raises(rp.ReplayError, match=r"air up to 1e\+308 mg at stroke 300"):
        _observe(u, y)


def test_estimates_lost_to_an_overflow_are_counted():
    u, y = _steps()
    y[300] = 1e308  # the observer's state overflows here, and stays so
    got = _observe(u, y)
    lost = int(np.count_nonzero(~np.isfinite(got.disturbance[300:])))
    m = got.report
    assert lost > 0 and m.estimates_invalid == lost and m.strokes_invalid == 0
    assert np.isfinite([m.rms_disturbance_mg, m.max_disturbance_mg]).all()
    assert np.isfinite(m.rms_equivalent_input_error_mg)
    # the figures are those of the strokes before it; a log without the spike loses none
    assert m.max_disturbance_mg == np.max(np.abs(got.disturbance[np.isfinite(got.disturbance)]))
    assert _observe(*_steps()).report.estimates_invalid == 0


def test_cli_refuses_an_absurd_stroke_log_and_writes_nothing(tmp_path: Path, capfd):
    u, y = _steps()
    log = _log_file(tmp_path, "x1e300.parquet", u * 1e300, y * 1e300)
    js, series, plot = tmp_path / "r.json", tmp_path / "r.csv", tmp_path / "r.png"
    argv = ["replay", str(log), "--json", str(js), "--series", str(series), "--plot", str(plot)]
    assert hil_main(argv) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x1e300.parquet"]


@pytest.fixture(scope="module")
def no_air_at_first(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("takeover") / "no_air.blf"
    run_bench(load_config(overrides=["faults.air_drop=[[0,150]]"]), 300, log=path)
    return path


def test_takeover_without_a_recorded_air_before_it_is_one_line(no_air_at_first, capfd):
    msgs = rp.read_log(no_air_at_first)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(rp.ReplayError, match="no stroke before 100 has a recorded air"):
            rp.takeover(load_config(), msgs, at=100, strokes=50)
    assert hil_main(["replay", str(no_air_at_first), "--takeover", "100"]) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "the first stroke with both is" in lines[0], lines
    # after the dropout the takeover runs
    r = rp.takeover(load_config(), msgs, at=200, strokes=50)
    assert np.isfinite([r.torque_before_takeover, r.torque_step_at_takeover]).all()


def test_a_stop_signal_after_the_last_stroke_leaves_a_whole_result(
    no_air_at_first, tmp_path: Path, monkeypatch, capfd
):
    assert threading.current_thread() is threading.main_thread()  # the bar's handler
    replay = rp.replay_log
    sent = []

    def replay_then_signal(*args, **kwargs):  # the signal arrives after the last stroke
        out = replay(*args, **kwargs)
        signal.raise_signal(signal.SIGINT)
        sent.append(True)
        return out

    monkeypatch.setattr(rp, "replay_log", replay_then_signal)
    js = tmp_path / "r.json"
    status = hil_main(["replay", str(no_air_at_first), "--json", str(js)])
    data = json.loads(js.read_text())
    assert sent  # the command replays through replay_log
    assert data["strokes"] == 300 and "partial" not in data and "stopped_by" not in data
    assert status == 0, capfd.readouterr().err


@pytest.mark.parametrize("content", [b"", b"1234567"])
def test_an_empty_or_tiny_trc_is_one_line(tmp_path: Path, content: bytes):
    # A subprocess: python-can's warning goes through the command's own log handler.
    log = tmp_path / "short.trc"
    log.write_bytes(content)
    run = subprocess.run(
        [sys.executable, "-m", "hil.cli", "replay", str(log)], capture_output=True, text=True
    )
    err = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(err) == 1 and "short.trc" in err[0], err


def _stop_at_stroke(n: int):  # type: ignore[no-untyped-def]
    """BatchProgress.__call__ with a real SIGINT raised once ``n`` strokes are done."""
    from ecu.progress import BatchProgress

    original = BatchProgress.__call__
    sent = []

    def call(self: BatchProgress, done: int) -> bool:
        if not sent and done >= n:
            sent.append(done)
            signal.raise_signal(signal.SIGINT)
        return original(self, done)

    return call


@pytest.mark.parametrize("suffix", [".parquet", ".blf"])
def test_a_stop_signal_writes_the_strokes_replayed_and_their_series(
    tmp_path: Path, monkeypatch, suffix: str
):
    """Streamed, a stop ends the replay at the stroke it came at: the JSON of the strokes so
    far, marked partial (the strokes asked for where the log says: a stroke log's rows),
    and the series file with those strokes."""
    import pandas as pd

    from ecu.progress import BatchProgress

    u, y = _steps()
    log = _log_file(tmp_path, "s.parquet", u, y)
    if suffix == ".blf":
        log = tmp_path / "s.blf"
        run_bench(load_config(), N, log=log)
    whole_js, whole_series = tmp_path / "whole.json", tmp_path / "whole.parquet"
    assert (
        hil_main(["replay", str(log), "--json", str(whole_js), "--series", str(whole_series)]) == 0
    )
    monkeypatch.setattr(BatchProgress, "__call__", _stop_at_stroke(250))
    js, series = tmp_path / "r.json", tmp_path / "r.parquet"
    assert hil_main(["replay", str(log), "--json", str(js), "--series", str(series)]) == 130
    data = json.loads(js.read_text())
    assert data["partial"] is True and data["strokes"] == 250 and "series" not in data
    if suffix == ".parquet":
        assert data["strokes_requested"] == N
    else:
        assert "strokes_requested" not in data  # a CAN log's length is known at its end only
    got, ref = pd.read_parquet(series), pd.read_parquet(whole_series)
    pd.testing.assert_frame_equal(got, ref.iloc[:250], check_exact=True)


def test_a_parquet_series_without_pyarrow_is_one_line_and_leaves_nothing(tmp_path: Path):
    """The series file is staged before the replay: a missing extra names it and removes it."""
    code = (
        "import sys\n"
        "sys.modules['pyarrow'] = sys.modules['pandas'] = None\n"
        "from hil.cli import main\n"
        f"sys.exit(main(['replay', {str(ROOT / 'tests/data/mvem_faults.csv')!r}, "
        f"'--series', {str(tmp_path / 's.parquet')!r}, '--json', {str(tmp_path / 'r.json')!r}]))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    err = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(err) == 1, done.stderr
    assert "'tables' extra" in err[0] and "--series" in err[0]
    assert list(tmp_path.iterdir()) == []
