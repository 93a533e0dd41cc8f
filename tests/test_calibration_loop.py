"""The calibration loop of issue 10, end to end through the command lines:

bench log of a plant → ``hil import --mapping ecu-dob`` → ``ecu identify`` → ``ecu tune-q``
on the identified box → ``hil bench --config`` with the identified [nominal] and the tuned
[observer], against the paper's Q on the same plant; and ``ecu analyze --box`` on the
identified box.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ecu.cli import main as ecu_main
from ecu.config import load_config
from hil.cli import main as hil_main

DATA = Path(__file__).resolve().parent / "data"
PAPER = ["--set", "observer.q_num=[0.3]", "--set", "observer.q_den=[1,-0.7]"]


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _calibrate(d: Path, log: Path, *plant: str, strokes: int = 1200) -> dict[str, dict]:
    """import → identify → tune-q → bench (tuned and paper's Q); the JSON of each step."""
    strokelog = d / "log.parquet"
    assert hil_main(["import", str(log), "--out", str(strokelog), "--mapping", "ecu-dob"]) == 0
    ident, nominal = d / "id.json", d / "id.toml"
    argv = ["identify", str(strokelog), "--json", str(ident), "--toml", str(nominal)]
    assert ecu_main([*argv, "--bootstrap", "40"]) == 0
    tuned, calibration = d / "tune.json", d / "calibration.toml"
    argv = ["tune-q", "--config", str(nominal), "--json", str(tuned), "--toml", str(calibration)]
    assert ecu_main([*argv, "--set", "tune.order=1"]) == 0
    out = {"identify": _json(ident), "tune": _json(tuned)}
    for name, extra in (("tuned", []), ("paper", PAPER)):
        js = d / f"bench_{name}.json"
        argv = ["bench", "--config", str(calibration), *plant, "--strokes", str(strokes)]
        assert hil_main([*argv, *extra, "--json", str(js)]) == 0
        out[name] = _json(js)
    cal = load_config(calibration)
    assert cal.observer.q_num == out["tune"]["q_num"]
    assert out["identify"]["parameters"]["K"] == cal.nominal.K
    return out


def _in_observer_mode(bench: dict, strokes: int) -> None:
    assert bench["final_mode"] == "OBSERVER_ACTIVE"
    assert bench["modes"]["OBSERVER_ACTIVE"] == bench["strokes"] == strokes


def test_dem_plant_loop(tmp_path: Path):
    """The DEM plant: the identified box is narrow (the fit is the plant to < 1 %), so a much
    faster Q is certified. With the plant identified this closely Δ ≈ 0 and the observer has
    nothing to reject: both Q give the same gear-shift error (the tuned one 0.02 % lower),
    an error that comes from the feed-forward of the identified K = 0.8 hitting the air
    limits (feed-forward only gives the same)."""
    log = tmp_path / "dem.blf"
    assert hil_main(["bench", "--strokes", "1200", "--log", str(log)]) == 0
    r = _calibrate(tmp_path, log)
    ident, tune = r["identify"], r["tune"]
    assert ident["d"] == 2 and ident["fit_percent"] > 99.9
    for name, truth in (("X", 0.07), ("F", 0.7), ("K", 0.8), ("eta", 0.35)):
        hw = ident["confidence_95"][name]["half_width"]
        assert abs(ident["parameters"][name] - truth) <= hw, name
        assert hw < 0.01 * truth, name  # narrow
    assert tune["certified_max_abs_q_delta"] <= tune["margin"] == 0.9
    assert tune["bandwidth"] > 2.0 * tune["paper_q"]["bandwidth"]
    for name in ("tuned", "paper"):
        _in_observer_mode(r[name], 1200)
    assert r["tuned"]["rms_error"] <= r["paper"]["rms_error"] * 1.001
    assert r["tuned"]["rms_error"] == pytest.approx(r["paper"]["rms_error"], rel=0.005)


def test_nonlinear_plant_loop_and_analyze_on_the_identified_box(tmp_path: Path):
    """The nonlinear plant's bench log (tests/data/mvem_gearshift.blf): the DEM fits it to
    ~76 % and the intervals are wide; the paper's Q is not certified over that box, the tuned
    Q is (and slower); on the same plant it tracks the gear shift better than the paper's Q
    (whose fast observer mostly feeds the torque sensor's noise back)."""
    r = _calibrate(tmp_path, DATA / "mvem_gearshift.blf", "--set", "plant.kind=mvem", strokes=900)
    tune = r["tune"]
    assert tune["certified_max_abs_q_delta"] <= 0.9
    assert not tune["paper_q"]["small_gain_certified"]
    assert tune["bandwidth"] < tune["paper_q"]["bandwidth"]
    for name in ("tuned", "paper"):
        _in_observer_mode(r[name], 900)
    assert r["tuned"]["rms_error"] < r["paper"]["rms_error"]

    # ecu analyze on the identified box: where each Q loses the small gain
    out = tmp_path / "analyze.json"
    argv = ["analyze", "--config", str(tmp_path / "calibration.toml")]
    argv += ["--box", str(tmp_path / "id.json"), "--json", str(out)]
    assert (
        ecu_main([*argv, "--set", "analysis.box.points=2", "--set", "analysis.frequencies=256"])
        == 0
    )
    data = _json(out)
    assert data["box_source"].startswith("identified")
    limits = {lim["label"]: lim for lim in data["small_gain_limits"]}
    assert set(limits) == {"paper", "configured"}
    paper, mine = limits["paper"], limits["configured"]
    assert not paper["small_gain_certified"] and paper["widening_limit"] < 1.0
    assert mine["small_gain_certified"]
    assert mine["certified_max_abs_q_delta"] == pytest.approx(
        tune["certified_max_abs_q_delta"], abs=2e-3
    )
    assert mine.get("widening_limit") is None or mine["widening_limit"] >= 1.0
    assert set(paper["lost_at"]) == {"K", "F", "X", "eta", "omega", "abs_q_delta"}
    assert data["robust_box"]["ranges"]["K"] == tune["box"]["K"]
