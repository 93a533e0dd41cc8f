"""The Monte-Carlo sweep of the uncertainty box (ecu.analysis.sampling) against the
per-plant frequency-domain loop of ecu.analysis (DobLoop), the exact binomial interval,
and its independence of how the chunks are run."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy.stats import beta

from ecu.analysis.loop import db, frequency_grid, sup_abs
from ecu.analysis.sampling import (
    ChunkSpec,
    SamplingProblem,
    clopper_pearson,
    evaluate_plants,
    sample_chunk,
    sample_study,
)
from ecu.analysis.study import loop_for
from ecu.config import load_config
from ecu.errors import ConfigError


def _oracle(cfg, K, F, X, eta):  # type: ignore[no-untyped-def]
    w = frequency_grid(cfg.analysis.frequencies)
    wb = np.array([cfg.analysis.bandwidth])
    out = []
    for k, f, x, e in zip(K, F, X, eta, strict=True):
        loop = loop_for(cfg, cfg.plant.dem().perturbed(K=k, F=f, X=x, eta=e))
        qd, qw = sup_abs(loop.response(w)["q_delta"], w)
        r = loop.response(wb)
        out.append((qd, qw, float(db(r["G_DOB"][0] / r["G_nom"][0]))))
    return np.array(out)


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        [
            "nominal.cylinders=6",
            "plant.cylinders=6",
            "nominal.K=0.2",
            "observer.q_num=[0.5]",
            "observer.q_den=[1.0, -0.5]",
            "observer.transport_delay=0",
        ],
    ],
    ids=["paper", "six-cylinders"],
)
def test_the_vectorised_figures_are_those_of_the_loop(overrides: list[str]):
    cfg = load_config(None, overrides)
    problem = SamplingProblem.from_config(cfg)
    rng = np.random.default_rng(11)
    n = 40
    K, F = rng.uniform(0.0, 1.0, n), rng.uniform(0.5, 0.9, n)
    X, eta = rng.uniform(0.03, 0.2, n), rng.uniform(0.25, 0.5, n)
    sup, at, mm = evaluate_plants(problem, K, F, X, eta)
    ref = _oracle(cfg, K, F, X, eta)
    assert sup == pytest.approx(ref[:, 0], rel=1e-9)
    assert np.array_equal(at, ref[:, 1])
    assert mm == pytest.approx(ref[:, 2], abs=1e-9)


def test_the_failure_count_is_that_of_the_loop_plant_by_plant():
    cfg = load_config(None, ["analysis.box.K=[0.0, 1.0]"])
    problem = SamplingProblem.from_config(cfg)
    res = sample_chunk(ChunkSpec(problem, 5, 0, 300))
    ref = _oracle(cfg, res.K, res.F, res.X, res.eta)
    assert np.count_nonzero(ref[:, 0] >= 1.0) == np.count_nonzero(res.sup_abs_q_delta >= 1.0)
    study = sample_study(cfg, 300, seed=5, chunk_size=300)
    fails = int(np.count_nonzero(ref[:, 0] >= 1.0))
    assert study.small_gain_failures == fails > 0
    assert study.failure_fraction == fails / 300
    lo, hi = study.failure_fraction_ci95
    assert lo < fails / 300 < hi
    assert study.worst["max_abs_q_delta"] == pytest.approx(ref[:, 0].max(), rel=1e-9)


def test_clopper_pearson_is_the_beta_quantile_interval():
    for k, n in ((0, 50), (3, 50), (50, 50), (4931, 100_000)):
        lo, hi = clopper_pearson(k, n)
        ref_lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
        ref_hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
        assert lo == pytest.approx(ref_lo, rel=1e-9, abs=1e-15)
        assert hi == pytest.approx(ref_hi, rel=1e-9, abs=1e-15)


def test_the_result_does_not_depend_on_how_the_chunks_are_run():
    cfg = load_config()
    serial = sample_study(cfg, 2000, seed=3, chunk_size=300)
    with ThreadPoolExecutor(3) as pool:

        def shuffled(fn, specs):  # type: ignore[no-untyped-def]
            return list(pool.map(fn, list(reversed(specs))))

        threaded = sample_study(cfg, 2000, seed=3, chunk_size=300, mapper=shuffled)
    assert threaded.to_json() == serial.to_json()
    assert serial.chunks == 7 and serial.samples == 2000
    other = sample_study(cfg, 2000, seed=4, chunk_size=300)
    assert other.max_abs_q_delta != serial.max_abs_q_delta


def test_the_sweep_runs_on_a_local_cluster():
    cfg = load_config()
    local = sample_study(cfg, 600, seed=1, chunk_size=200, workers=2)
    assert local.to_json() == sample_study(cfg, 600, seed=1, chunk_size=200).to_json()


def test_bad_input_is_refused():
    cfg = load_config()
    with pytest.raises(ConfigError, match="positive"):
        sample_study(cfg, 0)
    with pytest.raises(ConfigError, match="cylinders"):  # a plant of another engine
        sample_study(load_config(None, ["nominal.cylinders=6", "plant.cylinders=4"]), 10)


def test_ecu_analyze_samples_adds_the_sweep(tmp_path):
    import json

    from ecu.cli import main as ecu_main

    out = tmp_path / "a.json"
    assert ecu_main(["analyze", "--samples", "3000", "--seed", "3", "--json", str(out)]) == 0
    s = json.loads(out.read_text())["samples"]
    assert s["samples"] == 3000 and 0.0 < s["failure_fraction"] < 0.2
    lo, hi = s["failure_fraction_ci95"]
    assert lo <= s["failure_fraction"] <= hi
    assert ecu_main(["analyze", "--workers", "2"]) == 2  # only with --samples
