"""Shared fixtures: configurations that keep the loop linear (no limits reached), the size
of the properties' fuzzing, the network-namespace mark."""

from __future__ import annotations

import os
import shutil
import subprocess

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


FUZZ_ENV = "ECU_DOB_FUZZ_EXAMPLES"
"""Set (``ECU_DOB_FUZZ_EXAMPLES=N``), every property of the suite runs N examples: a long
fuzz. ``make test`` runs each with the few hundred it names."""


def fuzz_examples(default: int) -> int:
    """The examples a hypothesis property runs: ``default``, or :data:`FUZZ_ENV`'s N."""
    return int(os.environ.get(FUZZ_ENV) or default)


def _netns_available() -> bool:
    if shutil.which("unshare") is None:
        return False
    return (
        subprocess.run(["unshare", "-n", "true"], capture_output=True, check=False).returncode == 0
    )


needs_netns = pytest.mark.skipif(
    not _netns_available(), reason="needs `unshare -n` (root) for a private netns"
)
"""Tests that make a network namespace of their own (loopback only, no traffic leaves it)."""
