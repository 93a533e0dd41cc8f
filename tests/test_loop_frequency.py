"""The closed loop simulated in time has the frequency response of eq. 8."""

from __future__ import annotations

import numpy as np
import pytest

from ecu.analysis.loop import DobLoop
from ecu.analysis.study import loop_for
from hil.simulation import run_loop
from tests.conftest import linear_config

AMPLITUDE = 1.0  # N·m: small enough that the air command (≤ 80 mg/N·m) stays in range


def _measured_gain(cfg, omega: float, periods: int = 12) -> complex:
    """Complex gain r → y at ``omega`` from a steady sine, by correlation over whole periods."""
    n_period = 2 * np.pi / omega
    settle = 800
    n = settle + round(periods * n_period)
    k = np.arange(n)
    r = 100.0 + AMPLITUDE * np.sin(omega * k)
    y = run_loop(cfg, r).torque
    kk = k[settle:]
    # Least squares for y ≈ c + a sin + b cos on the settled part.
    A = np.column_stack([np.ones_like(kk), np.sin(omega * kk), np.cos(omega * kk)])
    coef, *_ = np.linalg.lstsq(A, y[settle:], rcond=None)
    return complex(coef[1], coef[2]) / AMPLITUDE  # sin → amplitude and phase as a complex number


@pytest.mark.parametrize("lam", [0, 1])
@pytest.mark.parametrize("preview", [True, False])
@pytest.mark.parametrize("omega", [0.02 * np.pi, 0.05 * np.pi, 0.2 * np.pi, 0.6 * np.pi])
def test_time_domain_loop_matches_eq8(lam, preview, omega):
    cfg = linear_config(
        "plant.K=0.8",
        "plant.eta=0.35",
        "plant.X=0.06",
        f"observer.transport_delay={lam}",
        f"feedforward.preview={str(preview).lower()}",
    )
    loop = loop_for(cfg, cfg.plant.dem())
    w = np.array([omega])
    resp = loop.response(w)
    # eq. 8 with the feed-forward in front: r → c = G̃_nom⁻¹ z^{d} (preview) or z^{−λ}.
    shift = cfg.nominal.d if preview else -lam
    g_nom_inv = cfg.nominal.dem().inverse_tf().freqresp(w)[0]
    predicted = resp["G_DOB"][0] * g_nom_inv * np.exp(1j * omega * shift)
    measured = _measured_gain(cfg, omega)
    assert abs(measured - predicted) < 1e-6 * max(1.0, abs(predicted))
    # and the rational form used for the closed-loop poles agrees with the pointwise one
    tracking = loop.tracking_tf(preview=preview, transport_delay=lam).freqresp(w)[0]
    assert abs(tracking - predicted) < 1e-9 * max(1.0, abs(predicted))


def test_g_dob_forms_of_eq8_and_eq12_agree():
    cfg = linear_config("plant.K=0.9", "plant.eta=0.3")
    loop: DobLoop = loop_for(cfg, cfg.plant.dem())
    w = np.linspace(0.01, np.pi, 100)
    r = loop.response(w)
    zl = np.exp(-1j * w * loop.loop_delay)
    q = loop.q.freqresp(w)
    eq8 = r["G_act"] * r["G_nom"] / ((1 - q * zl) * r["G_nom"] + q * zl * r["G_act"])
    np.testing.assert_allclose(r["G_DOB"], eq8, rtol=1e-10)


def test_closed_loop_poles_decide_stability_of_the_time_domain_loop():
    # A Q filter that is too aggressive for a badly mismatched plant: the exact test
    # predicts instability and the simulation must diverge; the paper's Q stays stable.
    bad = linear_config(
        "plant.K=0.0",
        "plant.eta=0.8",
        "observer.q_num=[0.9]",
        "observer.q_den=[1.0, -0.1]",
        "observer.transport_delay=1",
    )
    good = linear_config("plant.K=0.3", "plant.eta=0.45", "observer.transport_delay=1")
    for cfg, stable in ((bad, False), (good, True)):
        loop = loop_for(cfg, cfg.plant.dem())
        assert (loop.closed_loop_spectral_radius() < 1.0) is stable
        trace = run_loop(cfg, np.full(600, 100.0) + np.r_[np.zeros(50), np.ones(550)])
        tail = trace.torque[-100:]
        if stable:
            assert np.max(np.abs(tail - 101.0)) < 0.05
        else:  # diverges until the actuator limits hold it in a limit cycle
            assert np.std(tail) > 10.0
            assert trace.limited[-100:].any()
