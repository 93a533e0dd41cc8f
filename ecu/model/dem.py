"""The discrete event engine model (DEM) of the paper, eq. 1–6 and 13, for n cylinders.

Index k counts crank segments between successive firings: one stroke of a four-stroke engine
with n cylinders, 4π/n rad of crank (180° for the paper's n = 4). Per segment,

* fuel film (eq. 1), one puddle per cylinder, so the puddle recurs once per engine cycle,
  every n strokes (z⁻⁴ in the paper)::

      m_fp[k+n] = F·m_fp[k] + K·m_fi[k]
      m_f[k]    = (1−F)·m_fp[k] + (1−K)·m_fi[k]

* manifold air (eq. 2)::

      m_a[k+1] = m_a[k]/(1+X) + X/(1+X)·m_at[k+1]

* AFR regulator ``m_fi[k] = m_a[k]/AFR`` and the mean torque over the segment (eq. 3)::

      T[k] = H_u·η_i·m_f[k−d] / (4π/n)        (= (H_u/π)·η_i·m_f[k−d] for n = 4)

and their composition, the LTI model of eq. 4::

    G(z) = C'·z⁻ᵈ·((1−K) − (F−K) z⁻ⁿ) / ((1 − z⁻¹/(1+X))·(1 − F z⁻ⁿ)),
    C'   = H_u·η_i·n/(4π)/AFR·X/(1+X),

whose DC gain is ``H_u·η_i·n/(4π·AFR)`` (``H_u·η_i/(AFR·π)`` for n = 4). Writing the
numerator as ``(1−K) − (F−K) z⁻ⁿ`` (instead of the paper's ``1 − a z⁻ⁿ`` times ``C ∝ (1−K)``)
keeps K = 1 finite.

Units
-----
The equations are unit-agnostic: torque = ``H_u·η·mass / (4π/n)``. With masses in mg per
stroke and ``H_u`` in MJ/kg (= J/mg) torque comes out in N·m — the *physical* convention
of this project (gasoline ``H_u = 44`` MJ/kg, so 1 mg of fuel at η = 0.4 gives
5.6 N·m over a 180° segment of a four-cylinder engine). The paper's analysis normalises
``H_u = 1`` (torque in arbitrary units); select it with ``nominal.Hu = 1`` and
``plant.Hu = 1``.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import Field, model_validator

from ecu.errors import ConfigError, ModelError
from ecu.lti import TransferFunction
from ecu.section import Section

AFR_STOICH = 14.7
"""Stoichiometric air/fuel mass ratio of gasoline."""

HU_GASOLINE_MJ_PER_KG = 44.0
"""Lower heating value of gasoline, MJ/kg (= J/mg)."""

X_MIN = 1e-4
"""Smallest filling ratio X (a manifold ten thousand times the cylinder's volume)."""

ETA_MIN = 1e-4
"""Smallest indicated efficiency η."""

HU_MIN, HU_MAX = 0.5, 150.0
"""Range of the heating value H_u, MJ/kg (1 is the paper's normalisation)."""

DEFAULT_CYLINDERS = 4
"""The paper's engine: four cylinders, one 180° segment per stroke."""

MAX_CYLINDERS = 12
"""Largest cylinder count the model accepts."""

# The DEM's parameters, each bounded once where G̃⁻¹ stays finite (the DEM and the physical
# operating point share them).
Efficiency = Annotated[float, Field(ge=ETA_MIN, le=1.0, json_schema_extra={"unit": "–"})]
HeatingValue = Annotated[
    float, Field(ge=HU_MIN, le=HU_MAX, json_schema_extra={"unit": "MJ/kg (1: normalised)"})
]
Delay = Annotated[int, Field(ge=1, le=16, json_schema_extra={"unit": "strokes"})]
AirFuelRatio = Annotated[float, Field(ge=1.0, le=100.0, json_schema_extra={"unit": "–"})]
Cylinders = Annotated[int, Field(ge=1, le=MAX_CYLINDERS, json_schema_extra={"unit": "–"})]


def segment_angle_rad(cylinders: int = DEFAULT_CYLINDERS) -> float:
    """Crank angle of one segment (between successive firings) of a four-stroke engine
    with ``cylinders`` cylinders, rad: ``4π/n`` (π for n = 4)."""
    return 4.0 * math.pi / cylinders


def strokes_per_s(rpm: float, cylinders: int = DEFAULT_CYLINDERS) -> float:
    """Crank events per second at ``rpm`` rev/min: ``rpm/60 · n/2`` for a four-stroke
    engine (50 /s for four cylinders at 1500 rpm)."""
    return rpm * cylinders / 120.0


def stroke_period_s(rpm: float, cylinders: int = DEFAULT_CYLINDERS) -> float:
    """Duration of one segment at ``rpm`` rev/min, s: ``120/(rpm·n)`` (20 ms for four
    cylinders at 1500 rpm)."""
    return 120.0 / (rpm * cylinders)


def k_max_minimum_phase(F: float) -> float:
    """Largest fuel adhesion K for which the fuel path is minimum phase (eq. 6, 13).

    The zeros of ``(1−K) − (F−K) z⁻ⁿ`` lie on ``|z| = |a|^{1/n}`` with ``a = (F−K)/(1−K)``;
    ``|a| ≤ 1`` ⇔ ``K ≤ (1+F)/2`` for ``0 ≤ F < 1``, whatever the number of cylinders n.
    """
    return (1.0 + F) / 2.0


def require_same_cylinders(nominal: DemParameters, actual: DemParameters) -> None:
    """Refuse a nominal model and a plant of different engines (``nominal.cylinders`` ≠
    ``plant.cylinders``).

    Their transfer functions are both in strokes, but the wall film recurs every n strokes:
    comparing G_act with G_nom, or running the one's inverse on the other, only makes sense
    for one engine.

    Raises
    ------
    ConfigError
        Naming both keys.
    """
    if nominal.cylinders != actual.cylinders:
        raise ConfigError(
            f"nominal.cylinders = {nominal.cylinders} differs from plant.cylinders = "
            f"{actual.cylinders}: the nominal model and the plant must describe the same engine"
        )


class DemParameters(Section):
    """Parameters of the discrete event model at one operating point.

    Attributes
    ----------
    K : float
        Fuel adhesion: fraction of injected fuel that lands in the wall puddle, [0, 1].
    F : float
        Puddle retention per engine cycle (n strokes), ``exp(−4π/(ω_e τ_f))``, [0, 1).
    X : float
        Manifold filling ratio ``η_vol·V_d/(n·V_man)``, [10⁻⁴, 100].
    eta : float
        Indicated (thermal) efficiency η_i, [10⁻⁴, 1].
    Hu : float
        Fuel heating value: MJ/kg (= J/mg) in physical units, 1 in the paper's
        normalisation; [0.5, 150] (hydrogen is 120): a value near 0 makes G̃_nom⁻¹ infinite.
    d : int
        Combustion delay in strokes, from the segment that draws the charge to the segment
        whose torque it makes (2: intake → power stroke).
    afr : float
        Air/fuel mass ratio held by the AFR regulator, [1, 100].
    cylinders : int
        Number of cylinders n of the four-stroke engine, 1…12: a stroke (segment) spans
        4π/n rad of crank and each cylinder's wall film recurs every n strokes.

    Examples
    --------
    >>> from ecu.model import DemParameters
    >>> m = DemParameters()  # the defaults: the nominal model of the configuration
    >>> round(m.dc_gain, 4), round(m.steady_state_air(100.0), 2)  # N·m per mg, mg for 100 N·m
    (0.3811, 262.39)
    >>> round(m.zero_coefficient, 3), m.is_minimum_phase, m.perturbed(K=0.9).is_minimum_phase
    (0.4, True, False)
    >>> m.tf().order, round(m.tf().dc_gain(), 4)  # G(z) = z⁻ᵈ·G̃(z), eq. 4
    (6, 0.3811)
    """

    K: float = Field(0.5, ge=0.0, le=1.0, json_schema_extra={"unit": "–"})
    F: float = Field(0.7, ge=0.0, lt=1.0, json_schema_extra={"unit": "–"})
    X: float = Field(0.07, ge=X_MIN, le=100.0, json_schema_extra={"unit": "–"})
    eta: Efficiency = 0.4
    Hu: HeatingValue = HU_GASOLINE_MJ_PER_KG
    d: Delay = 2
    afr: AirFuelRatio = AFR_STOICH
    cylinders: Cylinders = DEFAULT_CYLINDERS

    # -- derived quantities -----------------------------------------------------------
    @property
    def zero_coefficient(self) -> float:
        """``a = (F−K)/(1−K)`` of eq. 4–6 (``±inf`` at K = 1 unless F = 1)."""
        if self.K == 1.0:
            return math.copysign(math.inf, self.F - self.K)
        return (self.F - self.K) / (1.0 - self.K)

    @property
    def is_minimum_phase(self) -> bool:
        """``|a| ≤ 1`` (eq. 6): no zero of G outside the unit circle."""
        return k_max_minimum_phase(self.F) >= self.K

    @property
    def has_stable_inverse(self) -> bool:
        """``|a| < 1``: every zero strictly inside the unit circle, so G̃⁻¹ is a stable filter.

        At the bound of eq. 13 (K = (1+F)/2, a = −1) the zeros sit on the unit circle: the
        model is minimum phase in the wide sense, but its inverse only marginally stable —
        it would ring for ever at the zeros' frequency. The observer and the feed-forward run
        that inverse, so they need this stricter condition.
        """
        return k_max_minimum_phase(self.F) > self.K

    @property
    def segment_angle(self) -> float:
        """Crank angle of one segment, ``4π/n`` rad (π for four cylinders)."""
        return segment_angle_rad(self.cylinders)

    @property
    def dc_gain(self) -> float:
        """Steady-state torque per unit throttle air, ``H_u·η/(AFR·4π/n)`` (N·m per mg;
        ``H_u·η/(AFR·π)`` for four cylinders)."""
        return self.Hu * self.eta / (self.afr * self.segment_angle)

    @property
    def torque_per_fuel(self) -> float:
        """``H_u·η/(4π/n)``: mean torque over a segment of one mass unit of fuel burnt in it
        (N·m per mg; ``H_u·η/π`` for four cylinders)."""
        return self.Hu * self.eta / self.segment_angle

    def undelayed_tf(self) -> TransferFunction:
        """G̃(z): eq. 4 without its delay z⁻ᵈ (throttle air → torque), z⁻⁴ → z⁻ⁿ."""
        X, F, K = self.X, self.F, self.K
        gain = self.torque_per_fuel / self.afr * X / (1.0 + X)
        gap = [0.0] * (self.cylinders - 1)  # the film recurs after n strokes
        num = [gain * (1.0 - K), *gap, -gain * (F - K)]
        den_air = [1.0, -1.0 / (1.0 + X)]
        den_fuel = [1.0, *gap, -F]
        return TransferFunction(num, den_air) * TransferFunction([1.0], den_fuel)

    def tf(self) -> TransferFunction:
        """G(z) = z⁻ᵈ·G̃(z), eq. 4."""
        return TransferFunction.delay(self.d) * self.undelayed_tf()

    def inverse_tf(self) -> TransferFunction:
        """G̃⁻¹(z), the stable causal inverse of the undelayed model.

        Raises
        ------
        ModelError
            If the model is not minimum phase (the inverse would be unstable) or K = 1
            (G̃ starts with a delay and has no causal inverse).
        """
        self.require_minimum_phase("model")
        return self.undelayed_tf().inverse()

    def require_minimum_phase(self, name: str = "nominal") -> None:
        """Refuse a model whose inverse is not a stable filter (eq. 6, 13; K < (1+F)/2)."""
        kmax = k_max_minimum_phase(self.F)
        if not self.is_minimum_phase:
            raise ModelError(
                f"{name} model is not minimum phase: K = {self.K:g} exceeds "
                f"(1+F)/2 = {kmax:g} for F = {self.F:g} (eq. 13); its inverse would be unstable"
            )
        if not self.has_stable_inverse:
            raise ModelError(
                f"{name} model is on the minimum-phase bound: K = {self.K:g} = (1+F)/2 puts its "
                "zeros on the unit circle and its inverse is only marginally stable; "
                f"use K < {kmax:g}"
            )
        if self.K >= 1.0:
            raise ModelError(f"{name} model has K = 1: G̃ has no causal inverse")

    def steady_state_torque(self, air_mg: float) -> float:
        """Torque at constant throttle air ``air_mg``."""
        return self.dc_gain * air_mg

    def steady_state_air(self, torque: float) -> float:
        """Throttle air that holds torque ``torque`` in steady state."""
        return torque / self.dc_gain

    def perturbed(self, **changes: float) -> DemParameters:
        """A copy with some parameters changed (validated)."""
        return type(self).model_validate({**self.model_dump(), **changes})


class PhysicalOperatingPoint(Section):
    """Physical quantities from which the DEM parameters follow (eq. 1–3).

    Attributes
    ----------
    rpm : float
        Engine speed, rev/min.
    tau_f : float
        Fuel film evaporation time constant, s.
    eta_vol : float
        Volumetric efficiency, –.
    displacement_l : float
        Engine displacement V_d, litres (all cylinders).
    manifold_volume_l : float
        Intake manifold volume V_man, litres.
    K, eta, Hu, d, afr, cylinders
        As in :class:`DemParameters`.
    """

    rpm: float = Field(1500.0, gt=0.0, le=12000.0)
    tau_f: float = Field(0.2, gt=0.0, le=100.0)
    eta_vol: float = Field(0.8, gt=0.0, le=1.5)
    displacement_l: float = Field(2.362, gt=0.0, le=100.0)
    manifold_volume_l: float = Field(6.75, gt=0.0, le=1000.0)
    K: float = Field(0.8, ge=0.0, le=1.0)
    eta: Efficiency = 0.4
    Hu: HeatingValue = HU_GASOLINE_MJ_PER_KG
    d: Delay = 2
    afr: AirFuelRatio = AFR_STOICH
    cylinders: Cylinders = DEFAULT_CYLINDERS

    @property
    def omega_e(self) -> float:
        """Crank speed ω_e, rad/s."""
        return self.rpm * 2.0 * math.pi / 60.0

    @property
    def stroke_period_s(self) -> float:
        """Duration of one segment (4π/n rad of crank), s (20 ms for four cylinders at
        1500 rpm)."""
        return stroke_period_s(self.rpm, self.cylinders)

    @model_validator(mode="after")
    def _finite(self) -> PhysicalOperatingPoint:
        if not math.isfinite(self.omega_e * self.tau_f):
            raise ValueError("rpm·tau_f must be finite")
        return self

    def to_dem(self) -> DemParameters:
        """F = exp(−4π/(ω_e τ_f)) (one puddle visit per cycle, whatever n), and
        X = η_vol V_d / (n V_man) (one cylinder's share of the displacement per stroke)."""
        n = self.cylinders
        F = math.exp(-4.0 * math.pi / (self.omega_e * self.tau_f))
        X = self.eta_vol * self.displacement_l / (n * self.manifold_volume_l)
        return DemParameters(
            K=self.K, F=F, X=X, eta=self.eta, Hu=self.Hu, d=self.d, afr=self.afr, cylinders=n
        )
