"""Electronic throttle: butterfly geometry, compressible orifice flow, its inverse and the actuator.

Orifice flow
------------
The throttle is an isentropic (isothermal-upstream) compressible orifice (Guzzella & Onder,
*Introduction to Modeling and Control of Internal Combustion Engine Systems*, 2nd ed. 2010,
ch. 2; Heywood, *Internal Combustion Engine Fundamentals*, 1988, App. C)::

    ṁ = c_d·A(α)·p_up/√(R·T_up)·Ψ(Π),        Π = p_down/p_up

    Ψ(Π) = √(γ·(2/(γ+1))^((γ+1)/(γ−1)))                      Π ≤ Π_cr   (choked)
    Ψ(Π) = √(2γ/(γ−1)·(Π^(2/γ) − Π^((γ+1)/γ)))               Π_cr < Π ≤ Π_li
    Ψ(Π) = Ψ(Π_li)·(1 − Π)/(1 − Π_li)                         Π_li < Π ≤ 1

with the critical ratio ``Π_cr = (2/(γ+1))^(γ/(γ−1))`` (0.528 for air). The exact Ψ has an
infinite slope at Π = 1, which makes the manifold equation infinitely stiff at wide-open
throttle; the last branch replaces it by a straight line to Ψ(1) = 0 above ``Π_li``
(the linearised flow function of Eriksson & Nielsen, *Modeling and Control of Engines and
Drivelines*, 2014). Reverse flow (manifold above ambient, possible only transiently) uses the
same function with upstream and downstream swapped, so ṁ is continuous through Π = 1.

Geometry
--------
Open area of a butterfly of bore D whose plate seals at ψ₀ from the bore cross-section,
opened by α (so the plate angle is ψ = ψ₀ + α), Heywood's (1988, ch. 7) open-area formula
without its shaft term::

    A(α) = A_open·(1 − cos(ψ₀+α)/cos ψ₀) + A_leak,      A_open = π D²/4 − D·d_shaft

The full-open area is reduced by the projected shaft ``D·d_shaft``; scaling the whole curve
by it is an approximation of Heywood's shaft term (exact at both ends, a few percent off in
between). ``A_leak`` is the clearance/bypass area that flows at the closed stop. The
formula is strictly increasing in α as long as ψ₀ + α ≤ 90°, which the parameters enforce,
so the inverse is closed-form.

Actuator
--------
The electronic throttle body (DC motor with a position controller) is modelled as a first-
order lag on the angle set-point, followed by a rate limit and the mechanical stops
(closed stop ~2–3°, wide-open stop ~85°). The set-point comes from the commanded air mass
per segment through the inverse of the orifice equation at the present manifold pressure
and engine speed — the usual air-charge → throttle-angle path of a torque-based ECU.

Units: pressures in Pa, temperatures in K, angles in degrees, mass flow in kg/s, air mass
per 180° segment in mg, speed in rev/min.
"""

from __future__ import annotations

import math

from pydantic import Field, model_validator

from ecu.model import stroke_period_s
from ecu.section import Section

R_AIR = 287.05
"""Specific gas constant of dry air, J/(kg·K)."""


def critical_pressure_ratio(gamma: float) -> float:
    """Π_cr = (2/(γ+1))^(γ/(γ−1)): below it the throat is sonic (0.528 for γ = 1.4)."""
    return math.pow(2.0 / (gamma + 1.0), gamma / (gamma - 1.0))


def _psi_exact(pr: float, gamma: float) -> float:
    """Subsonic isentropic flow function Ψ(Π) (no regularisation), Π in [Π_cr, 1]."""
    g = gamma
    val = 2.0 * g / (g - 1.0) * (pr ** (2.0 / g) - pr ** ((g + 1.0) / g))
    return math.sqrt(max(val, 0.0))


def _dpsi_exact(pr: float, gamma: float) -> float:
    """dΨ/dΠ of :func:`_psi_exact`."""
    g = gamma
    psi = _psi_exact(pr, g)
    if psi <= 0.0:
        return 0.0
    dval = (
        2.0
        * g
        / (g - 1.0)
        * ((2.0 / g) * math.pow(pr, 2.0 / g - 1.0) - ((g + 1.0) / g) * math.pow(pr, 1.0 / g))
    )
    return 0.5 * dval / psi


def flow_function(pr: float, gamma: float = 1.4, pr_linear: float = 0.99) -> float:
    """Regularised isentropic flow function Ψ(Π), dimensionless.

    Parameters
    ----------
    pr : float
        Pressure ratio Π = p_down/p_up, clipped to [0, 1].
    gamma : float
        Ratio of specific heats γ of the gas, –.
    pr_linear : float
        Π_li above which Ψ is a straight line to Ψ(1) = 0 (finite slope at Π = 1), –.

    Returns
    -------
    float
        Ψ(Π) ≥ 0; constant (choked) below the critical ratio.
    """
    pr = min(max(pr, 0.0), 1.0)
    pr_cr = critical_pressure_ratio(gamma)
    if pr <= pr_cr:
        return _psi_exact(pr_cr, gamma)
    if pr <= pr_linear:
        return _psi_exact(pr, gamma)
    return _psi_exact(pr_linear, gamma) * (1.0 - pr) / (1.0 - pr_linear)


def flow_function_derivative(pr: float, gamma: float = 1.4, pr_linear: float = 0.99) -> float:
    """dΨ/dΠ of :func:`flow_function` (0 when choked, finite everywhere), dimensionless."""
    pr = min(max(pr, 0.0), 1.0)
    pr_cr = critical_pressure_ratio(gamma)
    if pr <= pr_cr:
        return 0.0
    if pr <= pr_linear:
        return _dpsi_exact(pr, gamma)
    return -_psi_exact(pr_linear, gamma) / (1.0 - pr_linear)


segment_duration_s = stroke_period_s
"""Duration of one 180° crank segment, s (the project's one definition, ecu.model)."""


class ThrottleParams(Section):
    """Throttle body and electronic actuator.

    Attributes
    ----------
    bore_mm : float
        Throttle bore D, mm.
    shaft_mm : float
        Throttle shaft diameter d, mm (blocks ``D·d`` of the full-open area).
    seal_angle_deg : float
        Plate angle ψ₀ from the bore cross-section at which the plate seals, deg.
    leak_area_mm2 : float
        Clearance/bypass area that flows with the plate closed, mm².
    discharge_coefficient : float
        c_d of the orifice, –.
    gamma : float
        Ratio of specific heats of air, –.
    pr_linear : float
        Π_li of the regularised flow function, –.
    angle_min_deg : float
        Closed mechanical stop (opening angle from the sealed position), deg.
    angle_max_deg : float
        Wide-open stop, deg; ψ₀ + angle_max ≤ 90°.
    tau_s : float
        Time constant of the position-controlled actuator, s (0: no lag).
    rate_max_deg_per_s : float
        Largest angular speed of the plate, deg/s.
    """

    bore_mm: float = Field(60.0, gt=0.0, le=200.0, description="throttle bore D, mm")
    shaft_mm: float = Field(10.0, ge=0.0, le=50.0, description="shaft diameter d, mm")
    seal_angle_deg: float = Field(5.0, ge=0.0, lt=45.0, description="plate seal angle ψ₀, deg")
    leak_area_mm2: float = Field(3.0, ge=0.0, le=1000.0, description="closed-plate leak, mm²")
    discharge_coefficient: float = Field(0.8, gt=0.0, le=1.0, description="c_d, –")
    gamma: float = Field(1.4, gt=1.0, le=1.7, description="ratio of specific heats γ, –")
    pr_linear: float = Field(0.99, gt=0.6, lt=1.0, description="Π_li of Ψ, –")
    angle_min_deg: float = Field(3.0, ge=0.0, le=20.0, description="closed stop, deg")
    angle_max_deg: float = Field(85.0, gt=0.0, le=90.0, description="wide-open stop, deg")
    tau_s: float = Field(0.010, ge=0.0, le=1.0, description="actuator time constant, s")
    rate_max_deg_per_s: float = Field(900.0, gt=0.0, description="actuator rate limit, deg/s")

    @model_validator(mode="after")
    def _geometry(self) -> ThrottleParams:
        if self.angle_max_deg <= self.angle_min_deg:
            raise ValueError("throttle.angle_max_deg must exceed throttle.angle_min_deg")
        if self.seal_angle_deg + self.angle_max_deg > 90.0 + 1e-9:
            raise ValueError(
                "throttle.seal_angle_deg + throttle.angle_max_deg must not exceed 90° "
                "(the plate would close again past 90°)"
            )
        if self.shaft_mm >= self.bore_mm:
            raise ValueError("throttle.shaft_mm must be smaller than throttle.bore_mm")
        return self


class Throttle:
    """Butterfly geometry and orifice flow, forward and inverse.

    Parameters
    ----------
    params : ThrottleParams
        Throttle body.
    p_amb : float
        Ambient (upstream) pressure, Pa.
    t_amb : float
        Ambient (upstream) temperature, K.
    """

    def __init__(self, params: ThrottleParams, p_amb: float = 101325.0, t_amb: float = 298.15):
        self.params = params
        self.p_amb = p_amb
        self.t_amb = t_amb
        d = params.bore_mm * 1e-3
        self._a_open = math.pi * d * d / 4.0 - d * params.shaft_mm * 1e-3  # m²
        self._a_leak = params.leak_area_mm2 * 1e-6  # m²
        self._cos_seal = math.cos(math.radians(params.seal_angle_deg))

    # -- geometry -------------------------------------------------------------------
    def clip_angle(self, angle_deg: float) -> float:
        """The angle limited to the mechanical stops, deg."""
        return min(max(angle_deg, self.params.angle_min_deg), self.params.angle_max_deg)

    def effective_area(self, angle_deg: float) -> float:
        """c_d·A(α), m², for an opening angle α (deg, clipped to the stops)."""
        a = self.clip_angle(angle_deg)
        psi = math.radians(self.params.seal_angle_deg + a)
        geom = self._a_open * (1.0 - math.cos(psi) / self._cos_seal)
        return self.params.discharge_coefficient * (geom + self._a_leak)

    def angle_for_area(self, area_eff: float) -> float:
        """Inverse of :meth:`effective_area` without clipping, deg.

        Areas below the leak give angles below 0 and areas beyond the full-open area give
        angles beyond 90° − ψ₀ (returned as ±inf when the cosine leaves [−1, 1]), so the
        caller can tell saturation from the returned value.
        """
        geom = area_eff / self.params.discharge_coefficient - self._a_leak
        c = self._cos_seal * (1.0 - geom / self._a_open)
        if c > 1.0:
            return -math.inf
        if c < -1.0:
            return math.inf
        return math.degrees(math.acos(c)) - self.params.seal_angle_deg

    # -- flow -----------------------------------------------------------------------
    def _flow_constant(self, p_up: float) -> float:
        return p_up / math.sqrt(R_AIR * self.t_amb)

    def mass_flow(self, angle_deg: float, p_man: float) -> float:
        """Air mass flow through the throttle, kg/s (negative: back to ambient).

        Parameters
        ----------
        angle_deg : float
            Opening angle α, deg.
        p_man : float
            Manifold (downstream) pressure, Pa.
        """
        return self.mass_flow_and_derivative(angle_deg, p_man)[0]

    def mass_flow_and_derivative(self, angle_deg: float, p_man: float) -> tuple[float, float]:
        """Mass flow (kg/s) and its derivative with respect to p_man (kg/(s·Pa))."""
        pr_p = self.params
        area = self.effective_area(angle_deg)
        p_man = max(p_man, 0.0)
        if p_man <= self.p_amb:
            pr = p_man / self.p_amb
            k = area * self._flow_constant(self.p_amb)
            psi = flow_function(pr, pr_p.gamma, pr_p.pr_linear)
            dpsi = flow_function_derivative(pr, pr_p.gamma, pr_p.pr_linear)
            return k * psi, k * dpsi / self.p_amb
        # Reverse flow: the manifold is upstream; Π = p_amb/p_man.
        pr = self.p_amb / p_man
        psi = flow_function(pr, pr_p.gamma, pr_p.pr_linear)
        dpsi = flow_function_derivative(pr, pr_p.gamma, pr_p.pr_linear)
        c = area / math.sqrt(R_AIR * self.t_amb)
        flow = -c * p_man * psi
        dflow = -c * (psi - pr * dpsi)  # d/dp of p·Ψ(p_amb/p)
        return flow, dflow

    def air_per_segment(self, angle_deg: float, p_man: float, rpm: float) -> float:
        """Throttle air of one 180° segment at constant angle and pressure, mg."""
        return self.mass_flow(angle_deg, p_man) * segment_duration_s(rpm) * 1e6

    def angle_for_air_unclipped(self, air_mg: float, p_man: float, rpm: float) -> float:
        """Inverse orifice equation: the angle that passes ``air_mg`` per segment, deg.

        Not clipped to the stops (±inf if no finite angle can). Where the manifold is at
        or above ambient no forward flow is possible and the result is +inf.
        """
        if p_man >= self.p_amb:
            return math.inf if air_mg > 0.0 else -math.inf
        psi = flow_function(p_man / self.p_amb, self.params.gamma, self.params.pr_linear)
        mdot = air_mg * 1e-6 / segment_duration_s(rpm)
        area = mdot / (self._flow_constant(self.p_amb) * psi)
        return self.angle_for_area(area)

    def angle_for_air(self, air_mg: float, p_man: float, rpm: float) -> float:
        """:meth:`angle_for_air_unclipped` limited to the mechanical stops, deg."""
        return self.clip_angle(self.angle_for_air_unclipped(air_mg, p_man, rpm))

    def achievable_air(self, p_man: float, rpm: float) -> tuple[float, float]:
        """Air per segment (mg) at the closed and the wide-open stop for ``p_man``, ``rpm``."""
        lo = self.air_per_segment(self.params.angle_min_deg, p_man, rpm)
        hi = self.air_per_segment(self.params.angle_max_deg, p_man, rpm)
        return lo, hi


class ThrottleActuator:
    """Position-controlled throttle plate: first-order lag, rate limit, mechanical stops.

    Parameters
    ----------
    params : ThrottleParams
        Time constant, rate limit and stops.
    angle_deg : float
        Initial angle, deg.
    """

    def __init__(self, params: ThrottleParams, angle_deg: float | None = None) -> None:
        self.params = params
        self._angle = self._clip(params.angle_min_deg if angle_deg is None else angle_deg)

    def _clip(self, angle: float) -> float:
        return min(max(angle, self.params.angle_min_deg), self.params.angle_max_deg)

    @property
    def angle_deg(self) -> float:
        """Present plate opening angle, deg."""
        return self._angle

    def reset(self, angle_deg: float) -> None:
        """Put the plate at ``angle_deg`` (clipped to the stops), at rest."""
        self._angle = self._clip(angle_deg)

    def advance(self, setpoint_deg: float, dt_s: float) -> float:
        """Move the plate towards ``setpoint_deg`` for ``dt_s`` seconds; return the new angle.

        The lag is integrated exactly over the step (``exp(−dt/τ)``), the step is then
        limited to ``rate_max·dt`` and the result to the stops.
        """
        p = self.params
        target = self._clip(setpoint_deg)
        if p.tau_s > 0.0:
            lagged = target + (self._angle - target) * math.exp(-dt_s / p.tau_s)
        else:
            lagged = target
        max_move = p.rate_max_deg_per_s * dt_s
        move = min(max(lagged - self._angle, -max_move), max_move)
        self._angle = self._clip(self._angle + move)
        return self._angle
