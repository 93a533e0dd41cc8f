"""Engine models of the controller: the paper's discrete event model (DEM)."""

from ecu.model.dem import (
    AFR_STOICH,
    DEFAULT_CYLINDERS,
    MAX_CYLINDERS,
    DemParameters,
    PhysicalOperatingPoint,
    k_max_minimum_phase,
    require_same_cylinders,
    segment_angle_rad,
    stroke_period_s,
    strokes_per_s,
)

__all__ = [
    "AFR_STOICH",
    "DEFAULT_CYLINDERS",
    "MAX_CYLINDERS",
    "DemParameters",
    "PhysicalOperatingPoint",
    "k_max_minimum_phase",
    "require_same_cylinders",
    "segment_angle_rad",
    "stroke_period_s",
    "strokes_per_s",
]
