"""Shared fixtures: configurations that keep the loop linear (no limits reached)."""

from __future__ import annotations

import pytest

from hil.config import HilConfig as Config
from hil.config import load_config

WIDE_LIMITS = [
    "actuator.air_min_mg=0",
    "actuator.air_max_mg=1000",
    "actuator.rate_max_mg=100000",
    "actuator.limp_air_mg=100",
]


def linear_config(*overrides: str) -> Config:
    """Default configuration with actuator limits out of the way."""
    return load_config(overrides=[*WIDE_LIMITS, *overrides])


@pytest.fixture
def cfg() -> Config:
    return linear_config()
