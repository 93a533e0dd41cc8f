"""The shipped synthetic logs (tests/data): formats, the paper's claims, regression."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil import replay as rp
from hil.cli import main as hil_main
from hil.config import load_config

DATA = Path(__file__).parent / "data"
LOGS = ["mvem_gearshift.blf", "mvem_throttle_step.asc", "dem_nominal_sine.log", "mvem_faults.csv"]


def test_shipped_logs_are_small_and_labelled_synthetic():
    total = sum((DATA / name).stat().st_size for name in LOGS)
    assert total <= 1_000_000
    assert "SYNTHETIC" in (DATA / "README.md").read_text()
    assert len({Path(n).suffix for n in LOGS}) >= 3


@pytest.mark.parametrize("name", LOGS)
def test_every_shipped_log_replays(name):
    cfg = load_config()
    series = rp.strokes_from_log(rp.read_log(DATA / name), cfg)
    result = rp.observe_log(cfg, series)
    assert result.metrics["strokes"] >= 400
    assert np.all(np.isfinite(result.disturbance[1:]))


def test_nominal_plant_log_shows_almost_no_disturbance():
    cfg = load_config()
    r = rp.observe_log(cfg, rp.strokes_from_log(rp.read_log(DATA / "dem_nominal_sine.log"), cfg))
    assert r.metrics["max_disturbance_mg"] < 0.5  # CAN rounding only
    other = rp.observe_log(cfg, rp.strokes_from_log(rp.read_log(DATA / "mvem_gearshift.blf"), cfg))
    assert other.metrics["rms_disturbance_mg"] > 50 * r.metrics["rms_disturbance_mg"]


def test_throttle_step_log_equivalent_input_follows_the_air_step():
    cfg = load_config(overrides=["nominal.eta=0.345"])
    r = rp.observe_log(cfg, rp.strokes_from_log(rp.read_log(DATA / "mvem_throttle_step.asc"), cfg))
    q_v = r.equivalent_input_filtered
    before, after = np.mean(q_v[200:295]), np.mean(q_v[500:800])
    air_before, air_after = np.mean(r.series.air[200:295]), np.mean(r.series.air[500:800])
    # with η_nom matched, the equivalent input steps with the throttle air (within 10 %)
    assert after - before == pytest.approx(air_after - air_before, rel=0.1)


def test_faulty_log_counts_what_the_supervisor_rejects():
    cfg = load_config()
    series = rp.strokes_from_log(rp.read_log(DATA / "mvem_faults.csv"), cfg)
    # 4 corrupted torque frames; after the 3 dropped air frames the counter jumps by 4,
    # more than ecu.max_counter_delta = 3 allows: that frame is rejected too (P01's
    # "wrong sequence") and the next one resynchronises.
    assert series.supervision["EngineTorque"]["crc_errors"] == 4
    assert series.supervision["EngineAir"]["out_of_sequence"] == 1
    assert series.frames_rejected == 5
    assert series.assembly["incomplete"] == 8  # 4 without torque, 3 + 1 without air


@pytest.mark.parametrize("name", ["mvem_gearshift", "mvem_faults"])
def test_ecu_outputs_match_the_golden_record(name, tmp_path: Path):
    log = next(DATA / n for n in LOGS if n.startswith(name))
    assert (
        hil_main(
            [
                "replay",
                str(log),
                "--golden",
                str(DATA / "golden" / f"{name}.json"),
                "--json",
                str(tmp_path / "r.json"),
            ]
        )
        == 0
    )


def test_takeover_on_the_nonlinear_log():
    cfg = load_config(overrides=["plant.kind=mvem", "scenario.kind=gearshift"])
    msgs = rp.read_log(DATA / "mvem_gearshift.blf")
    r = rp.takeover(cfg, msgs, at=150, strokes=200).to_json()
    # the model's sensor noise (1 %, ~1 N·m) is all that separates it from the log
    assert abs(r["torque_step_at_takeover"]) < 4.0
    assert r["deadline_misses"] == 0
    assert r["final_mode"] == "OBSERVER_ACTIVE" and r["modes"]["LIMP"] == 0
    cmd = np.asarray(r["series"]["air_command"])
    assert np.max(np.abs(np.diff(cmd[:5]))) < 100.0  # no kick in the command
