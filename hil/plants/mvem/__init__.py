"""Nonlinear mean-value engine model (MVEM) of a 2.4 L NA four-cylinder, stroke by stroke.

The paper's discrete event model (eq. 1–3) is what the controller believes; this package
is the engine it is tried against. It is a mean-value model in the sense of Hendricks &
Sorenson (1990, "Mean value SI engine model for control studies", ACC) and Guzzella & Onder
(*Introduction to Modeling and Control of Internal Combustion Engine Systems*, 2nd ed. 2010,
ch. 2), integrated in the crank-angle domain with ``N`` sub-steps per 180° segment and
reported once per segment, as the plant protocol wants.

Modules
-------
:mod:`~hil.plants.mvem.params`
    The parameter sections, :class:`MvemParameters` and :func:`load_parameters` (TOML,
    overrides, validation); the 2AZ-FE class file is ``hil/plants/params/2az_fe.toml``.
:mod:`~hil.plants.mvem.physics`
    The physical relations without state: volumetric efficiency, cylinder flow, τ_f,
    indicated efficiency η_i(λ, spark, N), friction, pumping, road load, exhaust pressure.
:mod:`~hil.plants.mvem.paths`
    The exchangeable air path (electronic throttle, or the DEM mode's ideal one) and fuel
    path (port film with τ_f(p_m), or the DEM's constant F and K).
:mod:`~hil.plants.mvem.steady`
    Steady operating points (:class:`SteadyPoint`).
:mod:`~hil.plants.mvem.plant`
    :class:`MvemPlant`: the state, the crank-angle integration, the DEM mode.
:mod:`~hil.plants.mvem.linearise`
    The local DEM of the MVEM (:class:`LocalModel`).
:mod:`~hil.plants.mvem.experiment`
    The paper's throttle step (:func:`throttle_step_experiment`).

The sensors are :mod:`hil.plants.sensors`, the throttle's orifice and actuator
:mod:`hil.plants.throttle`.

Units: pressure Pa (kPa in the parameter file), air and fuel masses mg per segment, torque
N·m, speed rev/min (rad/s internally), angles deg, time s.
"""

from hil.plants.mvem.experiment import ThrottleStepResult, throttle_step_experiment
from hil.plants.mvem.linearise import LocalModel, local_model
from hil.plants.mvem.params import (
    CYLINDERS,
    DEFAULT_PARAMETER_FILE,
    FIRING_ORDER,
    AmbientParams,
    BreathingParams,
    CombustionParams,
    CrankParams,
    DynoParams,
    FrictionParams,
    FuelParams,
    GeometryParams,
    LoadParams,
    ManifoldParams,
    MvemParameters,
    SolverParams,
    VehicleParams,
    load_parameters,
)
from hil.plants.mvem.paths import (
    AirPath,
    FrozenFilm,
    FuelPath,
    IdealAirPath,
    PortFilm,
    ThrottleAirPath,
)
from hil.plants.mvem.physics import DemPhysics, EnginePhysics
from hil.plants.mvem.plant import MvemPlant
from hil.plants.mvem.steady import DemSteadyStates, SteadyPoint, SteadyStates, brentq

__all__ = [
    "CYLINDERS",
    "DEFAULT_PARAMETER_FILE",
    "FIRING_ORDER",
    "AirPath",
    "AmbientParams",
    "BreathingParams",
    "CombustionParams",
    "CrankParams",
    "DemPhysics",
    "DemSteadyStates",
    "DynoParams",
    "EnginePhysics",
    "FrictionParams",
    "FrozenFilm",
    "FuelParams",
    "FuelPath",
    "GeometryParams",
    "IdealAirPath",
    "LoadParams",
    "LocalModel",
    "ManifoldParams",
    "MvemParameters",
    "MvemPlant",
    "PortFilm",
    "SolverParams",
    "SteadyPoint",
    "SteadyStates",
    "ThrottleAirPath",
    "ThrottleStepResult",
    "VehicleParams",
    "brentq",
    "load_parameters",
    "local_model",
    "throttle_step_experiment",
]
