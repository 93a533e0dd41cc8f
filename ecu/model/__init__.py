"""Engine models of the controller: the paper's discrete event model (DEM)."""

from ecu.model.dem import (
    AFR_STOICH,
    DEFAULT_CYLINDERS,
    ETA_MIN,
    HU_MAX,
    HU_MIN,
    MAX_CYLINDERS,
    X_MIN,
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
    "ETA_MIN",
    "HU_MAX",
    "HU_MIN",
    "MAX_CYLINDERS",
    "X_MIN",
    "DemParameters",
    "PhysicalOperatingPoint",
    "k_max_minimum_phase",
    "require_same_cylinders",
    "segment_angle_rad",
    "stroke_period_s",
    "strokes_per_s",
]
