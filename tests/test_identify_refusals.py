"""``ecu identify``: a fit that does not beat the static baseline is no nominal model (its
TOML refused, its JSON and figures kept), and the fit's memory does not grow with the fits
of the multi-start (ratios within one run: no absolute memory is asserted)."""

from __future__ import annotations

import dataclasses
import json
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from ecu.cli import main as ecu_main
from ecu.identification import (
    IdentificationReport,
    IdentifyError,
    IdentifyOptions,
    StrokeLog,
    identify,
    simulate_segment,
)
from ecu.identification.export import nominal_toml
from tests.test_identify import _log_file

FAST = IdentifyOptions(bootstrap=0, delays=(1, 2, 3), max_nfev=60)


def _steps(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Air steps and the DEM's torque for them, with a little noise."""
    rng = np.random.default_rng(seed)
    u = 250.0 + 60.0 * np.repeat(rng.choice([-1.0, 1.0], n // 12 + 1), 12)[:n]
    y = simulate_segment(u, X=0.07, K=0.5, F=0.7, eta=0.35, d=2, Hu=44.0, afr=14.7, cylinders=4)
    return u, y + rng.normal(0.0, 0.3, n)


def _hostile(kind: str, n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    u, y = _steps(n, seed=3)
    if kind == "negative air":
        return -u, y
    return u, np.random.default_rng(4).normal(60.0, 5.0, n)  # a torque of noise


@pytest.mark.parametrize("kind", ["negative air", "noise"])
def test_a_fit_below_the_static_baseline_is_no_nominal_model(kind):
    u, y = _hostile(kind)
    r = identify([StrokeLog.from_arrays(u, y, name=kind)], options=FAST)
    base = max(0.0, r.baseline_fit_percent)
    assert not r.fit_percent > base
    why = r.nominal_refused
    assert why is not None and "does not beat the static baseline" in why
    assert f"{r.fit_percent:.2f} %" in why and f"{base:.2f} %" in why
    with pytest.raises(IdentifyError, match="does not beat the static baseline") as exc:
        nominal_toml(r)
    assert "\n" not in str(exc.value) and "no [nominal] written" in str(exc.value)
    # the JSON says so, and says it again when read back (tune-q, analyze)
    data = r.to_json()
    assert data["nominal_refused"] == why
    assert list(data).index("nominal_refused") == list(data).index("minimum_phase") + 1
    assert IdentificationReport.from_json(json.loads(json.dumps(data))).nominal_refused == why


def test_a_good_fit_is_not_refused_and_its_json_has_no_refusal():
    u, y = _steps(1200, seed=5)
    r = identify([StrokeLog.from_arrays(u, y)], options=FAST)
    assert r.nominal_refused is None and "nominal_refused" not in r.to_json()
    assert "[nominal]" in nominal_toml(r)
    # the refusal follows the figures, whatever wrote them: a null fit (NaN) is refused
    back = IdentificationReport.from_json({**r.to_json(), "fit_percent": None})
    assert math.isnan(back.fit_percent) and "does not beat" in (back.nominal_refused or "")


def test_cli_refuses_the_toml_and_keeps_the_json_and_figures(tmp_path: Path, capfd):
    u, y = _hostile("noise")  # (a negative air is the reader's to refuse)
    log = _log_file(tmp_path, "noise.parquet", u, y)
    js, toml, figs = tmp_path / "id.json", tmp_path / "id.toml", tmp_path / "figs"
    argv = ["identify", str(log), "--json", str(js), "--toml", str(toml), "--plot", str(figs)]
    assert ecu_main([*argv, "--bootstrap", "0", "--max-delay", "1"]) == 2
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "does not beat the static baseline" in lines[0], lines
    data = json.loads(js.read_text())
    assert f"{data['fit_percent']:.2f} %" in lines[0]
    assert data["nominal_refused"] in lines[0]
    assert not toml.exists()
    assert sorted(p.name for p in figs.iterdir()) == [
        "identify_confidence.png",
        "identify_fit.png",
        "identify_residuals.png",
    ]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left


def test_values_beyond_squaring_are_one_line_not_a_traceback():
    u, y = _steps(600, seed=8)
    with pytest.raises(IdentifyError, match="beyond what a least-squares fit can square"):
        identify([StrokeLog.from_arrays(u * 1e300, y * 1e300)], options=FAST)


# -- memory ----------------------------------------------------------------------------------


def _traced_peak(log: StrokeLog, delays: tuple[int, ...]) -> int:
    opts = IdentifyOptions(bootstrap=0, delays=delays, max_nfev=4)
    tracemalloc.start()
    try:
        identify([log], options=opts)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_the_multi_start_holds_no_solver_results():
    # every start of every candidate delay is kept (its optimum, for the likelihood
    # region): six delays must not hold more than one does
    u, y = _steps(3_000, seed=6)
    log = StrokeLog.from_arrays(u, y)
    one, six = _traced_peak(log, (2,)), _traced_peak(log, (1, 2, 3, 4, 5, 6))
    assert six < 1.25 * one, (six, one)


def test_the_json_does_not_convert_the_series():
    u, y = _steps(1200, seed=7)
    r = identify([StrokeLog.from_arrays(u, y)], options=FAST)
    long = dataclasses.replace(
        r, series={k: np.tile(np.asarray(v), 200) for k, v in r.series.items()}
    )  # 240 000 strokes of series
    tracemalloc.start()
    try:
        short_json = r.to_json()
        small = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        assert long.to_json() == short_json
        big = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert big < 2 * small + 100_000, (big, small)


def test_the_figures_without_matplotlib_name_the_plots_extra(monkeypatch):
    import importlib
    import sys

    from ecu.extras import MissingExtraError

    monkeypatch.delitem(sys.modules, "ecu.identification.plots", raising=False)
    for name in ("matplotlib", "matplotlib.pyplot"):
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(MissingExtraError, match=r"ecu identify --plot needs the 'plots' extra"):
        importlib.import_module("ecu.identification.plots")
