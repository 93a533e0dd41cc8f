"""The paper's §4.3 statements, asserted on ``ecu analyze``'s results."""

from __future__ import annotations

import numpy as np
import pytest

from ecu.analysis.study import ANALYZE_PRESET, analyze
from ecu.config import load_config


@pytest.fixture(scope="module")
def result():
    return analyze(load_config(preset=ANALYZE_PRESET, overrides=["analysis.box.points=3"]))


def _row(result, k):
    return next(r for r in result.sweep if abs(r.K_act - k) < 1e-9)


def test_sweep_covers_k_act_0_to_1(result):
    assert [round(r.K_act, 6) for r in result.sweep] == [round(0.1 * i, 6) for i in range(11)]
    assert result.bandwidth == pytest.approx(0.05 * np.pi)
    assert result.k_nom_max_minimum_phase == pytest.approx(0.85)
    assert result.loop_delay == 2  # the paper's eq. 8


def test_gdob_matches_gnom_within_a_few_db_up_to_k_08(result):
    for r in result.sweep:
        if r.K_act <= 0.8 + 1e-9:
            assert abs(r.gdob_error_db_at_bandwidth) < 4.0
        else:
            assert abs(r.gdob_error_db_at_bandwidth) > 5.0
    assert _row(result, 0.5).gdob_error_db_at_bandwidth == pytest.approx(0.0, abs=1e-9)


def test_small_gain_holds_for_every_k_act(result):
    assert all(r.small_gain_ok and r.max_abs_q_delta < 1.0 for r in result.sweep)
    assert all(r.closed_loop_stable for r in result.sweep)
    # |QΔ| grows with the distance from K_nom, symmetric in this model
    assert _row(result, 0.0).max_abs_q_delta > _row(result, 0.3).max_abs_q_delta
    assert _row(result, 1.0).max_abs_q_delta > _row(result, 0.7).max_abs_q_delta


def test_gact_spreads_at_the_bandwidth(result):
    g = [r.gact_db_at_bandwidth for r in result.sweep]
    # DC gain H_u η/(14.7π) = −41.2 dB; at ω_b the K_act family spreads by several dB
    assert max(g) < -41.0
    assert 4.0 < max(g) - min(g) < 12.0


def test_robust_box_finds_its_worst_case(result):
    box = result.robust_box
    assert box.cases == 3**4
    worst = box.worst
    assert worst.max_abs_q_delta >= max(r.max_abs_q_delta for r in result.sweep) - 1e-9
    assert set(worst.at.to_json()) == {"K", "F", "X", "eta"}


def test_json_has_the_keys_of_the_command_line_contract(result):
    """docs/reference/json.md: the top-level and per-row keys of ``ecu analyze --json``."""
    out = result.to_json()
    assert list(out) == [
        "bandwidth",
        "k_nom_max_minimum_phase",
        "sweep",
        "nominal",
        "actual",
        "q",
        "loop_delay",
        "nominal_zero_coefficient",
        "frequencies",
        "robust_box",
        "units",  # the README's promise (issue 12)
    ]
    assert out["units"]["bandwidth"] == "rad/stroke"
    row = out["sweep"][0]
    assert list(row)[:5] == [
        "K_act",
        "gact_db_at_bandwidth",
        "gdob_error_db_at_bandwidth",
        "max_abs_q_delta",
        "small_gain_ok",
    ]
    assert row == result.sweep[0].to_json()
    assert row["small_gain_ok"] is result.sweep[0].small_gain_ok
    box = out["robust_box"]
    assert box["worst"]["at"] == result.robust_box.worst.at.to_json()
    assert box["small_gain_ok"] == (box["small_gain_ok_cases"] == box["cases"])
    assert box["closed_loop_stable"] == (box["closed_loop_stable_cases"] == box["cases"])
    assert "K" not in out["actual"] and out["nominal"]["K"] == 0.5


def test_small_gain_is_sufficient_not_necessary():
    """Case by case over the box: sup|QΔ| < 1 implies exact stability (sufficiency); and
    some cases fail the small gain test yet are stable (it is not necessary)."""
    import itertools

    from ecu.analysis.loop import frequency_grid, sup_abs
    from ecu.analysis.study import loop_for

    cfg = load_config(preset=ANALYZE_PRESET)
    w = frequency_grid(1024)
    base = cfg.plant.dem()
    passed = conservative = 0
    for K, F, X, eta in itertools.product(
        np.linspace(0, 1, 5),
        np.linspace(0.6, 0.8, 3),
        np.linspace(0.05, 0.09, 3),
        np.linspace(0.3, 0.5, 5),
    ):
        loop = loop_for(cfg, base.perturbed(K=K, F=F, X=X, eta=eta))
        qd, _ = sup_abs(loop.response(w)["q_delta"], w)
        stable = loop.closed_loop_spectral_radius() < 1.0
        if qd < 1.0:
            assert stable, (K, F, X, eta)
            passed += 1
        elif stable:
            conservative += 1
    assert passed > 0 and conservative > 0
