"""``ecu identify``: the nominal DEM (X, F, K, η, d) fitted to a stroke log, with its
uncertainty (output-error least squares, Jacobian and block-bootstrap intervals)."""

from ecu.identify.fit import IdentifyOptions, fit_percent, identify
from ecu.identify.report import IdentificationReport, ParameterInterval, SpeedSchedule
from ecu.identify.simulate import simulate_segment
from ecu.identify.strokelog import IdentifyError, StrokeData, read_stroke_log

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
