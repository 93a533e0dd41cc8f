"""The DEM plant with a torque sensor (``plant.torque_noise_*``): noise of the configured rms
about the true torque, reproducible from its seed, consistent between peek and step, and
refused on the nonlinear plant (which has its own sensors)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecu.errors import EcuDobError
from hil.config import load_config
from hil.plants import DemPlant
from hil.plants.sensed import SensedPlant
from hil.simulation import make_plant


def _run(plant, air: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    peeked, reported = [], []
    for a in air:
        peeked.append(plant.peek_torque())
        reported.append(plant.step(float(a)).torque)
    return np.array(peeked), np.array(reported)


def test_noise_has_the_configured_rms_about_the_true_torque():
    cfg = load_config(
        overrides=[
            "plant.torque_noise_rel=0.01",
            "plant.torque_noise_abs_nm=0.2",
            "plant.noise_seed=3",
        ]
    )
    noisy = make_plant(cfg)
    assert isinstance(noisy, SensedPlant)
    true = DemPlant(cfg.plant.dem(), rpm=cfg.plant.rpm)
    air = 200.0 + 40.0 * np.sin(np.arange(20000) * 0.05)
    for p in (noisy, true):
        p.reset_steady(200.0)
    peeked, measured = _run(noisy, air)
    _, exact = _run(true, air)
    assert np.array_equal(peeked, measured)  # what peek promises, step reports
    z = (measured - exact) / np.hypot(0.01 * exact, 0.2)
    assert abs(float(np.mean(z))) < 0.03 and float(np.std(z)) == pytest.approx(1.0, abs=0.02)
    again = make_plant(cfg)
    again.reset_steady(200.0)
    assert np.array_equal(_run(again, air)[1], measured)  # the seed reproduces the run


def test_no_noise_is_the_dem_plant_itself():
    assert type(make_plant(load_config())) is DemPlant


def test_noise_on_the_nonlinear_plant_is_refused():
    with pytest.raises(EcuDobError, match=r"plant\.mvem\.sensors"):
        load_config(overrides=["plant.kind=mvem", "plant.torque_noise_rel=0.01"])


def test_spark_passes_through_the_sensor():
    cfg = load_config(overrides=["plant.torque_noise_abs_nm=1e-9"])
    plant = make_plant(cfg)
    plant.reset_steady(200.0)
    base = plant.peek_torque()
    plant.set_spark_efficiency(0.5)
    assert plant.peek_torque() == pytest.approx(0.5 * base, rel=1e-6)
    assert math.isfinite(plant.step(200.0).torque)
