"""``ecu identify``: the nominal DEM (X, F, K, η, d) fitted to a stroke log, with its
uncertainty (output-error least squares, Jacobian and block-bootstrap intervals).

The names are loaded on first use (:mod:`ecu.lazy`): reading a log for an identification
(:mod:`ecu.identification.logs`, on the stroke-log format of :mod:`ecu.strokelog`) does not pull
in the fit's scipy.optimize and scipy.stats.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecu.lazy import lazy_exports

if TYPE_CHECKING:
    from ecu.identification.fit import IdentifyOptions, fit_percent, identify
    from ecu.identification.logs import IdentifyError, read_stroke_log
    from ecu.identification.report import IdentificationReport, ParameterInterval, SpeedSchedule
    from ecu.identification.simulate import simulate_segment
    from ecu.strokelog import StrokeLog

_WHERE = {
    "IdentifyOptions": "ecu.identification.fit",
    "fit_percent": "ecu.identification.fit",
    "identify": "ecu.identification.fit",
    "IdentificationReport": "ecu.identification.report",
    "ParameterInterval": "ecu.identification.report",
    "SpeedSchedule": "ecu.identification.report",
    "simulate_segment": "ecu.identification.simulate",
    "IdentifyError": "ecu.identification.logs",
    "read_stroke_log": "ecu.identification.logs",
    "StrokeLog": "ecu.strokelog",
}

__all__ = [
    "IdentificationReport",
    "IdentifyError",
    "IdentifyOptions",
    "ParameterInterval",
    "SpeedSchedule",
    "StrokeLog",
    "fit_percent",
    "identify",
    "read_stroke_log",
    "simulate_segment",
]


__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
