"""Steady operating points of the mean-value engine model.

A steady state at constant throttle holds the manifold where throttle air equals cylinder
air, the film at its fixed point and the crankshaft where brake torque equals the load (at
the dyno's speed, the vehicle's start or the speed of balance with the road load).
:class:`SteadyStates` finds them through the physical throttle; :class:`DemSteadyStates`
through the ideal throttle of the DEM mode (any air flows, at the frozen speed).

Units: air mg per segment, pressure Pa, speed rev/min (rad/s where named ω), torque N·m,
angles deg.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hil.plants.mvem.params import MvemParameters
from hil.plants.mvem.physics import DemPhysics, EnginePhysics, omega_to_rpm, rpm_to_omega
from hil.plants.throttle import Throttle


def brentq(f: Callable[[float], float], a: float, b: float, **kwargs: Any) -> float:
    """scipy's root finder, imported on first use (scipy.optimize costs ~0.4 s to import,
    which every node process would pay at start)."""
    from scipy.optimize import brentq as _brentq

    return float(_brentq(f, a, b, **kwargs))


@dataclass(frozen=True)
class SteadyPoint:
    """A steady operating point at constant throttle.

    Attributes
    ----------
    rpm : float
        Engine speed, rev/min.
    air_mg : float
        Throttle air = cylinder air per segment, mg.
    manifold_pressure_pa : float
        p_m, Pa.
    throttle_angle_deg : float
        Opening angle, deg (nan with an ideal throttle).
    indicated_torque_nm, brake_torque_nm : float
        Gross indicated and brake torque, N·m.
    saturated : bool
        The requested air was out of reach; the throttle sits on a stop.
    """

    rpm: float
    air_mg: float
    manifold_pressure_pa: float
    throttle_angle_deg: float
    indicated_torque_nm: float
    brake_torque_nm: float
    saturated: bool


class SteadyStates:
    """Steady states through the physical throttle.

    Parameters
    ----------
    physics : EnginePhysics
        The engine's relations.
    throttle : Throttle
        The throttle's orifice.

    Notes
    -----
    Every method takes the spark advance ``spark_deg`` (deg BTDC) the torques are for.
    """

    def __init__(self, physics: EnginePhysics, throttle: Throttle) -> None:
        self.physics = physics
        self.params: MvemParameters = physics.params
        self.throttle = throttle
        p = self.params
        self.omega_set = rpm_to_omega(p.load.dyno.rpm)
        self.omega_min = rpm_to_omega(p.crank.rpm_min)
        self.omega_max = rpm_to_omega(p.crank.rpm_max)

    def brake_torque(
        self, p_man: float, air: float, rpm: float, spark_deg: float
    ) -> tuple[float, float]:
        """Gross indicated and brake torque of a steady charge ``air`` (mg) at ``p_man``, N·m."""
        ph = self.physics
        charge = (air, air / self.params.fuel.afr, p_man)
        ti = ph.charge_torque(charge, rpm, spark_deg)
        tb = ti - ph.friction_torque(rpm, ti) - ph.pumping_torque(p_man, rpm)
        return ti, tb

    def point(
        self, rpm: float, p_man: float, air: float, angle: float, sat: bool, spark_deg: float
    ) -> SteadyPoint:
        """The :class:`SteadyPoint` of a balanced manifold, with its torques."""
        ti, tb = self.brake_torque(p_man, air, rpm, spark_deg)
        return SteadyPoint(rpm, air, p_man, angle, ti, tb, sat)

    def _pressure_for_angle(self, angle: float, rpm: float) -> float:
        omega = rpm_to_omega(rpm)
        thr, ph = self.throttle, self.physics

        def balance(p: float) -> float:
            return thr.mass_flow(angle, p) * 1e6 / omega - ph.cylinder_flow(p, rpm)[0]

        return float(brentq(balance, 1.0, ph.p_amb, xtol=1e-9, rtol=1e-15, maxiter=200))

    def for_angle(self, angle: float, omega: float, spark_deg: float) -> SteadyPoint:
        """Steady state with the plate at ``angle`` (deg, clipped to the stops) at ω (rad/s)."""
        rpm = omega_to_rpm(omega)
        a = self.throttle.clip_angle(angle)
        p_man = self._pressure_for_angle(a, rpm)
        air = self.physics.cylinder_air(p_man, rpm)
        return self.point(rpm, p_man, air, a, a != angle, spark_deg)

    def for_air(self, air: float, omega: float, spark_deg: float) -> SteadyPoint:
        """Steady state at throttle air ``air`` (mg) at ω (rad/s); out of the throttle's
        reach the plate sits on its stop (and the air is the stop's)."""
        rpm = omega_to_rpm(omega)
        ph = self.physics
        lo_stop, hi_stop = self.params.throttle.angle_min_deg, self.params.throttle.angle_max_deg
        air = max(air, 0.0)
        if ph.cylinder_air(ph.p_amb, rpm) <= air:
            return self.for_angle(hi_stop, omega, spark_deg)  # beyond wide-open throttle

        def excess(p: float) -> float:
            return ph.cylinder_air(p, rpm) - air

        p_man = float(brentq(excess, 1.0, ph.p_amb, xtol=1e-9, rtol=1e-15, maxiter=200))
        angle = self.throttle.angle_for_air_unclipped(air, p_man, rpm)
        if angle < lo_stop:
            return self.for_angle(lo_stop, omega, spark_deg)
        if angle > hi_stop:
            return self.for_angle(hi_stop, omega, spark_deg)
        return self.point(rpm, p_man, air, angle, False, spark_deg)

    def speed(self, point_at: Callable[[float], SteadyPoint]) -> float:
        """Speed of the steady state (rad/s): the dyno's, the vehicle's start or its balance.

        Raises
        ------
        ValueError
            Vehicle mode without ``initial_rpm`` and no speed of balance.
        """
        if self.params.load.kind != "vehicle":
            return self.omega_set
        start = self.params.load.vehicle.initial_rpm
        if start is not None:
            return min(max(rpm_to_omega(start), self.omega_min), self.omega_max)
        lo, hi = self.omega_min, self.omega_max

        def surplus(omega: float) -> float:
            pt: SteadyPoint = point_at(omega)
            return pt.brake_torque_nm - self.physics.road_load_torque(omega_to_rpm(omega))

        if surplus(lo) < 0.0 or surplus(hi) > 0.0:
            raise ValueError(
                "vehicle mode: no speed within [crank.rpm_min, crank.rpm_max] where brake "
                "torque and road load balance at this throttle (set load.vehicle.initial_rpm)"
            )
        return float(brentq(surplus, lo, hi, xtol=1e-9, rtol=1e-15, maxiter=200))

    def air_for_torque(self, torque: float, spark_deg: float) -> float:
        """Throttle air (mg) whose steady state at the dyno speed gives indicated torque
        ``torque`` (N·m); bisection on the monotonic steady map between the throttle stops."""
        omega = rpm_to_omega(self.params.load.dyno.rpm)
        stops = self.params.throttle
        lo = self.for_angle(stops.angle_min_deg, omega, spark_deg).air_mg
        hi = self.for_angle(stops.angle_max_deg, omega, spark_deg).air_mg

        def torque_at(air: float) -> float:
            return self.for_air(air, omega, spark_deg).indicated_torque_nm

        if torque_at(lo) >= torque:
            return lo
        if torque_at(hi) <= torque:
            return hi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if torque_at(mid) < torque:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)


class DemSteadyStates(SteadyStates):
    """Steady states of the DEM mode: the ideal throttle passes any air (even negative), at
    the frozen speed, through the linear cylinder flow of :class:`DemPhysics`."""

    def __init__(self, physics: DemPhysics, throttle: Throttle) -> None:
        super().__init__(physics, throttle)
        self.dem_physics = physics

    def for_air(self, air: float, omega: float, spark_deg: float) -> SteadyPoint:
        """Steady state at throttle air ``air`` (mg) at the frozen speed (ω is not used)."""
        rpm = self.params.load.dyno.rpm
        ph = self.dem_physics
        p_man = air / (math.pi * ph.q_coeff * ph.eta_vol)
        return self.point(rpm, p_man, air, math.nan, False, spark_deg)
