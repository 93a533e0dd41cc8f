"""How air and fuel reach the cylinder: the plant's exchangeable paths.

The plant (:class:`hil.plants.mvem.plant.MvemPlant`) picks one implementation of each once,
in its constructor, and its segment loop calls them without asking which it has:

* :class:`AirPath`: what flows past the throttle. :class:`ThrottleAirPath` is the physical
  electronic throttle (:mod:`hil.plants.throttle`): compressible orifice with choking,
  butterfly area, actuator with lag, rate limit and stops. The commanded throttle air
  becomes an angle set-point through the inverse orifice equation at the present manifold
  pressure and speed. :class:`IdealAirPath` (the DEM mode) lets the command flow exactly.
* :class:`FuelPath`: what the port film passes to the cylinder. :class:`PortFilm` is one
  puddle per intake port that evaporates with τ_f(p_m) (Hendricks & Sorenson 1990; paper
  eq. 1). Integrating the film ODE over the 4 strokes between two intakes of the same port
  gives eq. 1 exactly with ``F = exp(−∫dt/τ_f)``, which the film accumulates over the
  sub-steps (``exp(−4π/(ω τ_f))`` at constant speed and pressure). :class:`FrozenFilm`
  (the DEM mode) holds F and K constant.

What the sensors report is the third exchangeable part, :class:`hil.plants.sensors.Measurement`.

Units: air and fuel masses mg per segment, flows mg per crank radian, pressure Pa, speed
rev/min (rad/s where named ω), angles deg, time s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from hil.plants.mvem.params import CYLINDERS
from hil.plants.throttle import Throttle, ThrottleActuator


# ====================================================================================
# Air
# ====================================================================================
class AirPath(Protocol):
    """What flows into the manifold for the segment's command."""

    @property
    def angle_deg(self) -> float:
        """Present throttle opening angle, deg (nan without a plate)."""
        ...

    def reset(self, angle_deg: float) -> None:
        """Settle at the angle of a steady point, deg."""
        ...

    def require_plate(self, action: str) -> None:
        """Raise ValueError (naming ``action``) if there is no plate to set by angle."""
        ...

    def command_air(self, air_mg: float, p_man: float, rpm: float) -> None:
        """Take the segment's throttle-air command ``air_mg`` (mg) at ``p_man`` (Pa), ``rpm``."""
        ...

    def command_angle(self, angle_deg: float) -> None:
        """Take the segment's throttle set-point ``angle_deg`` (deg)."""
        ...

    def flow(self, dt: float, p_man: float, omega: float) -> tuple[float, float]:
        """Throttle air per crank radian q_th (mg/rad) and ∂q_th/∂p_m (mg/(rad·Pa)) over
        the next sub-step of ``dt`` s at manifold pressure ``p_man`` (Pa) and ω (rad/s)."""
        ...


class ThrottleAirPath:
    """The electronic throttle: set-point from the inverse orifice, actuator, orifice flow.

    A non-finite command holds the last set-point (nothing raises in the loop).

    Parameters
    ----------
    throttle : Throttle
        Orifice and butterfly.
    actuator : ThrottleActuator
        The plate's position control.
    """

    def __init__(self, throttle: Throttle, actuator: ThrottleActuator) -> None:
        self.throttle = throttle
        self.actuator = actuator
        self._setpoint = throttle.params.angle_min_deg

    @property
    def angle_deg(self) -> float:
        """Present plate angle, deg."""
        return self.actuator.angle_deg

    def reset(self, angle_deg: float) -> None:
        """Plate at rest at ``angle_deg`` (clipped), set-point there, deg."""
        self.actuator.reset(angle_deg)
        self._setpoint = self.actuator.angle_deg

    def require_plate(self, action: str) -> None:
        """There is a plate: nothing to raise."""

    def command_air(self, air_mg: float, p_man: float, rpm: float) -> None:
        """Set-point from the inverse orifice equation at the present state."""
        self._hold(self.throttle.angle_for_air(air_mg, p_man, rpm))

    def command_angle(self, angle_deg: float) -> None:
        """Set-point ``angle_deg`` directly."""
        self._hold(angle_deg)

    def _hold(self, setpoint: float) -> None:
        self._setpoint = setpoint if math.isfinite(setpoint) else self._setpoint

    def flow(self, dt: float, p_man: float, omega: float) -> tuple[float, float]:
        """Move the plate for ``dt`` s; orifice flow at the sub-step's mean angle."""
        a0 = self.actuator.angle_deg
        a1 = self.actuator.advance(self._setpoint, dt)
        mdot, dmdot = self.throttle.mass_flow_and_derivative(0.5 * (a0 + a1), p_man)
        return mdot * 1e6 / omega, dmdot * 1e6 / omega


class IdealAirPath:
    """The DEM mode's throttle: the command flows exactly, uniformly over the segment."""

    def __init__(self) -> None:
        self._q = 0.0

    @property
    def angle_deg(self) -> float:
        """No plate: nan."""
        return math.nan

    def reset(self, angle_deg: float) -> None:
        """Nothing to settle."""

    def require_plate(self, action: str) -> None:
        """Always raises: the ideal throttle takes air, not angle."""
        raise ValueError(f"the DEM mode has an ideal throttle: {action}, not angle")

    def command_air(self, air_mg: float, p_man: float, rpm: float) -> None:
        """The segment's air, spread over its π rad of crank."""
        self._q = air_mg / math.pi

    def command_angle(self, angle_deg: float) -> None:
        """Always raises: the ideal throttle takes air, not angle."""
        self.require_plate("command air")

    def flow(self, dt: float, p_man: float, omega: float) -> tuple[float, float]:
        """The commanded flow, independent of the manifold."""
        return self._q, 0.0


# ====================================================================================
# Fuel
# ====================================================================================
class FuelPath(Protocol):
    """The port fuel film between injector and cylinder (paper eq. 1)."""

    def reset(self, m_fi: float, omega: float, p_man: float) -> None:
        """Steady film for ``m_fi`` mg injected per segment at ω (rad/s) and ``p_man`` (Pa)."""
        ...

    def evaporate(self, dt: float, p_man: float) -> None:
        """Account a sub-step of ``dt`` s at manifold pressure ``p_man`` (Pa)."""
        ...

    def intake(self, slot: int, m_fi: float) -> float:
        """Inject ``m_fi`` mg into the port of ``slot`` in intake; return the fuel into the
        cylinder, mg."""
        ...


class PortFilm:
    """One puddle per port, evaporating with τ_f(p_m) (F accumulated over the sub-steps).

    Parameters
    ----------
    tau_f : callable
        τ_f(p_m), s.
    K : float
        Fuel adhesion, –.
    """

    def __init__(self, tau_f: Callable[[float], float], K: float) -> None:
        self._tau_f = tau_f
        self.K = K
        self._puddle = [0.0] * CYLINDERS
        self._acc = 0.0
        self._visit = [0.0] * CYLINDERS

    def reset(self, m_fi: float, omega: float, p_man: float) -> None:
        """Puddle fixed point of eq. 1 (m_fp = F·m_fp + K·m_fi) at constant ω and p_m."""
        seg_exponent = math.pi / (omega * self._tau_f(p_man))
        F = math.exp(-4.0 * seg_exponent)
        self._puddle = [self.K * m_fi / (1.0 - F)] * CYLINDERS
        # ∫dt/τ_f so far, and its value at each port's last intake: the port visited at the
        # end of segment s has evaporated for 3 − s segments since its last visit.
        self._acc = 0.0
        self._visit = [-(CYLINDERS - 1 - s) * seg_exponent for s in range(CYLINDERS)]

    def evaporate(self, dt: float, p_man: float) -> None:
        """Accumulate dt/τ_f(p_m)."""
        self._acc += dt / self._tau_f(p_man)

    def intake(self, slot: int, m_fi: float) -> float:
        """Eq. 1 with F = exp(−∫dt/τ_f) since the port's last intake."""
        F = math.exp(-(self._acc - self._visit[slot]))
        K = self.K
        self._visit[slot] = self._acc
        m_fp = self._puddle[slot]
        m_f = (1.0 - F) * m_fp + (1.0 - K) * m_fi  # eq. 1, into the cylinder
        self._puddle[slot] = F * m_fp + K * m_fi  # what the port holds for its next intake
        return m_f


class FrozenFilm:
    """The DEM mode's film: eq. 1 with constant F and K.

    Parameters
    ----------
    F, K : float
        Puddle retention per engine cycle and fuel adhesion, –.
    """

    def __init__(self, F: float, K: float) -> None:
        self.F = F
        self.K = K
        self._puddle = [0.0] * CYLINDERS

    def reset(self, m_fi: float, omega: float, p_man: float) -> None:
        """Puddle fixed point of eq. 1 (m_fp = F·m_fp + K·m_fi)."""
        self._puddle = [self.K * m_fi / (1.0 - self.F)] * CYLINDERS

    def evaporate(self, dt: float, p_man: float) -> None:
        """F is constant: nothing to accumulate."""

    def intake(self, slot: int, m_fi: float) -> float:
        """Eq. 1."""
        F, K = self.F, self.K
        m_fp = self._puddle[slot]
        m_f = (1.0 - F) * m_fp + (1.0 - K) * m_fi  # eq. 1, into the cylinder
        self._puddle[slot] = F * m_fp + K * m_fi  # what the port holds for its next intake
        return m_f
