"""``ecu identify``: the nominal DEM (X, F, K, η, d) fitted to a stroke log, with its
uncertainty (output-error least squares, Jacobian and block-bootstrap intervals).

The names are loaded on first use (PEP 562): the stroke-log reader
(:mod:`ecu.identify.strokelog`, which ``hil.recording`` uses) does not pull in the fit's
scipy.optimize and scipy.stats.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ecu.identify.fit import IdentifyOptions, fit_percent, identify
    from ecu.identify.report import IdentificationReport, ParameterInterval, SpeedSchedule
    from ecu.identify.simulate import simulate_segment
    from ecu.identify.strokelog import IdentifyError, StrokeData, read_stroke_log

_WHERE = {
    "IdentifyOptions": "fit",
    "fit_percent": "fit",
    "identify": "fit",
    "IdentificationReport": "report",
    "ParameterInterval": "report",
    "SpeedSchedule": "report",
    "simulate_segment": "simulate",
    "IdentifyError": "strokelog",
    "StrokeData": "strokelog",
    "read_stroke_log": "strokelog",
}

__all__ = [
    "IdentificationReport",
    "IdentifyError",
    "IdentifyOptions",
    "ParameterInterval",
    "SpeedSchedule",
    "StrokeData",
    "fit_percent",
    "identify",
    "read_stroke_log",
    "simulate_segment",
]


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module 'ecu.identify' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"ecu.identify.{where}"), name)
    globals()[name] = value
    return value
