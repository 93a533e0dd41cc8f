"""Progress bars and the orderly stop: a stop signal writes the results so far, marked
partial (issue 12, item 3)."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import ecu.progress as progress_mod
from ecu.errors import ConfigError
from ecu.interrupt import Interrupted
from ecu.progress import BatchProgress, mark_partial, progress_only
from hil.cli import main as hil_main
from hil.config import HilConfig
from hil.simulation import run_loop, simulate

DATA = Path(__file__).resolve().parent / "data"
HIL = str(Path(sys.executable).parent / "hil")


def _interrupt_at(n: int, unit: str = "strokes", sig: int = signal.SIGINT):
    """Patch BatchProgress so that the signal arrives once ``n`` units of ``unit`` are done
    (a real signal, raised in this process at that point: deterministic)."""
    original = BatchProgress.__call__
    sent = {"done": False}

    def call(self: BatchProgress, done: int) -> bool:
        if not sent["done"] and self.unit == unit and done >= n:
            sent["done"] = True
            signal.raise_signal(sig)
        return original(self, done)

    return call


def test_a_stopped_simulation_is_the_simulation_of_the_strokes_done():
    cfg = HilConfig()
    with BatchProgress("test", 2 * 5000, enabled=False) as bar:

        def hook(done: int) -> bool:
            if done == 1234:
                signal.raise_signal(signal.SIGINT)
            return bar(done)

        result = simulate(cfg, 5000, on_stroke=hook)
    assert bar.stopped and bar.signal_name == "SIGINT"
    n = len(result.with_observer.torque)
    assert n == 1234 == result.report.strokes
    assert len(result.feedforward_only.torque) == n  # the second run covers the same strokes
    whole = simulate(cfg, n)  # independently: a run of exactly those strokes
    assert result.report.rms_error == pytest.approx(whole.report.rms_error, rel=1e-12)
    assert result.report.rms_error_feedforward_only == pytest.approx(
        whole.report.rms_error_feedforward_only, rel=1e-12
    )
    np.testing.assert_array_equal(result.with_observer.mode, whole.with_observer.mode)


def test_run_loop_without_a_hook_runs_to_the_end_and_a_true_answer_stops_it():
    cfg = HilConfig()
    ref = np.full(300, 80.0)
    seen: list[int] = []
    trace = run_loop(cfg, ref, on_stroke=lambda d: seen.append(d) or d >= 100)
    assert len(trace.torque) == 100 == len(trace.mode) == len(trace.reference)
    assert seen == list(range(1, 101))
    assert len(run_loop(cfg, ref).torque) == 300


def test_a_second_signal_stops_at_once_and_the_handlers_are_restored():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Interrupted) as exc, BatchProgress("t", 10, enabled=False) as bar:
        signal.raise_signal(signal.SIGTERM)
        assert bar.stopped and bar(1) is True
        signal.raise_signal(signal.SIGTERM)
    assert exc.value.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before


def test_too_little_done_to_report_leaves_as_the_interrupt():
    with pytest.raises(Interrupted), BatchProgress("t", 10, enabled=False):
        signal.raise_signal(signal.SIGHUP)
        raise ConfigError("scenario.settle_strokes = 200 leaves no strokes to evaluate")


def test_an_unstoppable_bar_leaves_the_signals_alone():
    before = signal.getsignal(signal.SIGINT)
    with BatchProgress("t", None, enabled=False, stoppable=False):
        assert signal.getsignal(signal.SIGINT) is before


def test_the_bar_draws_on_a_terminal_only(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    out = Tty()
    with BatchProgress("hil simulate", 1000, stream=out) as bar:
        assert bar.enabled
        for k in range(1, 1001):
            bar(k)
        bar.redraw()
    assert "hil simulate" in out.getvalue()
    plain = io.StringIO()
    with BatchProgress("hil simulate", 1000, stream=plain) as bar:
        assert not bar.enabled
        bar(500)
    assert plain.getvalue() == ""
    # -q: no bar even on a terminal
    monkeypatch.setattr(sys, "stderr", Tty())
    args = SimpleNamespace(quiet=0)
    assert BatchProgress.for_command(args, "x", 1).enabled  # type: ignore[arg-type]
    args.quiet = 1
    assert not BatchProgress.for_command(args, "x", 1).enabled  # type: ignore[arg-type]


def test_progress_only_shifts_and_never_stops():
    seen: list[int] = []
    hook = progress_only(lambda d: seen.append(d) or True, 100)
    assert hook is not None and hook(5) is False and seen == [105]
    assert progress_only(None) is None


def test_mark_partial():
    bar = BatchProgress("t", 1, enabled=False)
    assert mark_partial({"strokes": 3}, bar, 10) == {"strokes": 3}
    bar.signum = signal.SIGINT
    assert mark_partial({"strokes": 3}, bar, 10) == {
        "strokes": 3, "partial": True, "stopped_by": "SIGINT", "strokes_requested": 10,
    }  # fmt: skip
    assert "strokes_requested" not in mark_partial({}, bar, None)


def test_hil_simulate_stopped_by_sigint_writes_partial_results(tmp_path: Path):
    """A real SIGINT to a running ``hil simulate``: once it has logged 10 % (-v), the
    signal; the JSON and the plot are written, marked partial; status 130."""
    js, fig = tmp_path / "s.json", tmp_path / "s.png"
    proc = subprocess.Popen(
        [HIL, "-v", "simulate", "--strokes", "100000", "--json", str(js), "--plot", str(fig)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    for line in proc.stderr:
        if "10 %" in line:
            proc.send_signal(signal.SIGINT)
            break
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 128 + signal.SIGINT, err
    data = json.loads(js.read_text())
    assert data["partial"] is True and data["stopped_by"] == "SIGINT"
    assert data["strokes_requested"] == 100000
    assert 20000 <= data["strokes"] < 100000  # 10 % of the two runs' 200000
    assert fig.stat().st_size > 0
    assert "stopped by SIGINT after" in err and "marked partial" in err
    assert f"{data['strokes']} strokes" in out


def test_hil_bench_in_process_stopped_by_sigterm_writes_partial_results(
    tmp_path: Path, monkeypatch, capfd
):
    monkeypatch.setattr(BatchProgress, "__call__", _interrupt_at(400, sig=signal.SIGTERM))
    js, fig = tmp_path / "b.json", tmp_path / "b.png"
    argv = ["bench", "--strokes", "1500", "--json", str(js), "--plot", str(fig)]
    assert hil_main(argv) == 128 + signal.SIGTERM
    data = json.loads(js.read_text())
    assert data["partial"] is True and data["stopped_by"] == "SIGTERM"
    assert data["strokes"] == 400 and data["strokes_requested"] == 1500
    assert data["modes"]["OBSERVER_ACTIVE"] > 0
    assert data["simulate_rms_error"] is not None  # the offline run of the strokes done
    assert fig.stat().st_size > 0
    assert "stopped by SIGTERM after 400 of 1500 strokes" in capfd.readouterr().err


def test_hil_bench_stopped_before_its_first_stroke_writes_nothing(
    tmp_path: Path, monkeypatch, capfd
):
    monkeypatch.setattr(BatchProgress, "__call__", _interrupt_at(0))
    js = tmp_path / "b.json"
    assert hil_main(["bench", "--strokes", "1500", "--json", str(js)]) == 128 + signal.SIGINT
    assert not js.exists() and not list(tmp_path.iterdir())
    assert "stopped by SIGINT" in capfd.readouterr().err


def test_hil_replay_stopped_writes_the_strokes_replayed(tmp_path: Path, monkeypatch):
    log = DATA / "mvem_gearshift.blf"
    whole = tmp_path / "whole.csv"
    assert hil_main(["replay", str(log), "--series", str(whole)]) == 0
    monkeypatch.setattr(BatchProgress, "__call__", _interrupt_at(300))
    js, fig, part = tmp_path / "r.json", tmp_path / "r.png", tmp_path / "part.csv"
    argv = ["replay", str(log), "--json", str(js), "--plot", str(fig), "--series", str(part)]
    assert hil_main(argv) == 130
    data = json.loads(js.read_text())
    assert data["partial"] is True and data["strokes"] == 300
    assert "strokes_requested" not in data  # a CAN log does not say how many it holds
    rows = whole.read_text().splitlines()
    assert part.read_text().splitlines() == rows[:301]  # the header and the strokes done
    assert fig.stat().st_size > 0


def test_no_hook_cost_when_nothing_is_drawn():
    """Without a bar or a view the hook only compares a count (no clock, no drawing)."""
    bar = BatchProgress("t", None, enabled=False)
    calls = {"n": 0}

    def fail(*_: object) -> None:
        calls["n"] += 1

    bar.redraw = fail  # type: ignore[method-assign]
    for k in range(1, 10_000):
        bar(k)
    assert calls["n"] == 0
    assert progress_mod.CHECK_EVERY > 1


def test_a_stage_that_cannot_stop_early_stops_at_once():
    with pytest.raises(Interrupted), BatchProgress("reading", None, enabled=False) as bar:
        bar.defer = False
        signal.raise_signal(signal.SIGINT)
    with BatchProgress("reading", None, enabled=False) as bar:
        bar.defer = False
        bar.phase("decoding", 10, "frames")  # counted work: a stop request again
        signal.raise_signal(signal.SIGINT)
        assert bar(1) is True


def test_a_streamed_import_reports_the_strokes_written(tmp_path: Path):
    """``hil import`` streams its strokes to the Parquet file and counts them on the bar's
    hook as it goes: rising, ending at the strokes of the summary."""
    from hil.recording import load_mapping
    from hil.recording.importer import import_to_parquet

    seen: list[int] = []
    out = tmp_path / "drive.parquet"
    log = DATA / "real" / "log_typical_20180429_140259.csv"
    summary = import_to_parquet(
        log, load_mapping("me7logger"), out, chunk_samples=200, on_stroke=seen.append
    )
    assert len(seen) > 3 and seen == sorted(seen)
    assert seen[-1] == summary.strokes


def test_analyze_counts_the_plants_of_its_box_and_its_samples():
    """``ecu analyze`` reports the robust box's plants (points⁴ in all) and the random
    sweep's plants chunk by chunk to the bar's hook; the figures do not depend on it."""
    from ecu.analysis.sampling import sample_study
    from ecu.analysis.study import analyze
    from ecu.config import load_config

    cfg = load_config(overrides=["analysis.box.points=3", "analysis.frequencies=128"])
    seen: list[int] = []
    with_hook = analyze(cfg, on_plant=seen.append)
    assert seen == list(range(1, 82))
    assert with_hook.to_json() == analyze(cfg).to_json()
    chunks: list[int] = []
    s = sample_study(cfg, 2500, chunk_size=1000, on_plant=chunks.append)
    assert chunks == [1000, 2000, 2500] and s.samples == 2500


def test_identify_counts_its_bootstrap_refits():
    """``ecu identify``'s bar counts the bootstrap's refits (most of its time on a long log);
    the result does not depend on the hook."""
    from ecu.identification import IdentifyOptions, identify
    from ecu.strokelog import StrokeLog

    rng = np.random.default_rng(1)
    air = 200.0 + np.repeat(rng.uniform(-40.0, 40.0, 40), 15)
    torque = 0.6 * np.convolve(air, np.ones(3) / 3.0, mode="same") + rng.normal(0, 0.5, air.size)
    log = StrokeLog.from_arrays(air, torque, name="steps")
    opts = IdentifyOptions(bootstrap=6, delays=(1, 2))
    seen: list[int] = []
    a = identify([log], options=opts, on_refit=seen.append)
    assert seen == list(range(6))
    assert a.to_json() == identify([log], options=opts).to_json()
