"""``ecu tune-q``: the fastest Q filter whose robust stability (small gain, sup|QΔ| ≤ margin)
is certified over an uncertainty box of the actual plant."""

from ecu.tuning.box import BOX_AXES, UncertaintyBox
from ecu.tuning.certify import Certificate, WorstPoint, certify, delta_envelope, delta_response
from ecu.tuning.report import QFigures, SmallGainLimit, TuneReport, small_gain_limit, tune
from ecu.tuning.synth import PAPER_Q, Design, rejection_bandwidth, synthesise

__all__ = [
    "BOX_AXES",
    "PAPER_Q",
    "Certificate",
    "Design",
    "QFigures",
    "SmallGainLimit",
    "TuneReport",
    "UncertaintyBox",
    "WorstPoint",
    "certify",
    "delta_envelope",
    "delta_response",
    "rejection_bandwidth",
    "small_gain_limit",
    "synthesise",
    "tune",
]
