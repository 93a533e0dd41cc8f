"""The physical relations of the mean-value engine model, without plant state.

:class:`EnginePhysics` evaluates the engine's relations over its parameters; the plant
(:mod:`hil.plants.mvem.plant`) integrates them. :class:`DemPhysics` is the same engine
reduced to the paper's LTI DEM (the DEM mode): constant η_vol and η_i.

Breathing
---------
*Cylinder flow* (isothermal manifold, Guzzella & Onder, *Introduction to Modeling and
Control of Internal Combustion Engine Systems*, 2nd ed. 2010, ch. 2), per crank radian::

    q_cyl = η_vol(p_m, N)·p_m·V_d/(4π·R·T_m)

so one segment (π rad) draws ``m_a = η_vol·p_m·V_d/(4·R·T_m)``, the paper's cylinder air,
and the per-segment pole rate of the manifold is ``X = η_vol·V_d/(4·V_m)`` (eq. 2) at
constant η_vol.

*Volumetric efficiency* (Guzzella & Onder ch. 2; Eriksson & Nielsen, *Modeling and
Control of Engines and Drivelines*, 2014): a speed factor times the residual-gas
expansion factor::

    η_vol = η_N(N)·(r_c − (p_e/p_m)^(1/n))/(r_c − 1),   η_N = η_peak − c_N·((N − N_peak)/1000)²
    p_e   = p_amb + Δp_e,rated·(p_m/p_amb · N/N_rated)²     (exhaust back-pressure)

Fuel film
---------
One puddle per intake port (Hendricks & Sorenson 1990, "Mean value SI engine model for
control studies", ACC; paper eq. 1). A fraction K of the injected fuel lands in the puddle,
which evaporates with time constant τ_f(p_m) = τ_ref·(p_m/p_ref)^n_τ (its integration over
the strokes is in :class:`hil.plants.mvem.paths.PortFilm`).

Torque
------
Paper eq. 3: the charge of segment k burns in segment k+d::

    T_i[k+d] = H_u/π · η_i · m_f[k],   η_i = η_max·η_ω(N)·η_load(p_m)·η_λ(λ)·η_θ(θ)

with λ the air/fuel ratio actually in the cylinder over 14.7; η_λ = λ·τ(λ)/τ(1),
``τ(λ) = 1 − c_λ(λ − λ_pk)²`` the relative torque at constant air, which peaks slightly
rich (Heywood, *Internal Combustion Engine Fundamentals*, 1988, effect of the equivalence
ratio on IMEP: maximum near λ ≈ 0.9, a slope of about −0.3 per unit λ at λ = 1; lean
charges convert their fuel better, rich ones leave fuel unburnt); spark
η_θ = 1 − c_θ(θ − θ_MBT)² (Eriksson & Nielsen 2014: ignition efficiency polynomial in the
deviation from MBT);
η_ω = 1 − c_ω·ln²(N/N_opt) (heat loss at low speed); η_load = 1 − c_p(1 − p_m/p_amb)²
(residual gas dilution at light load). ``T_i`` is the *gross* indicated torque the
in-cylinder pressure integral gives, what the ECU controls.

Losses
------
Pumping ``T_p = (p_e − p_m)·V_d/(4π)`` (Guzzella & Onder ch. 2); friction from the ETH
correlation (Inhelder 1996, as given in Guzzella & Onder ch. 2 and Eriksson & Nielsen
2014)::

    FMEP = ξ_aux·[(0.464 + 0.0072·c_m^1.8)·10⁵ + 0.0215·p_me]·√(0.075/B)   (Pa, c_m in m/s)

with the gross IMEP standing in for the brake p_me (avoids an algebraic loop; 2 % of it).
A vehicle's road load (rolling, grade, aerodynamic drag) is referred to the crankshaft
through one fixed gear.

Units: pressure Pa, air and fuel masses mg per segment, torque N·m, speed rev/min (rad/s
where named ω), angles deg, time s.
"""

from __future__ import annotations

import math

from ecu.model import AFR_STOICH, DemParameters
from hil.plants.mvem.params import MvemParameters
from hil.plants.throttle import R_AIR

TWO_PI = 2.0 * math.pi
FOUR_PI = 4.0 * math.pi

Charge = tuple[float, float, float]
"""A cylinder charge: air (mg), fuel (mg) and the manifold pressure it was drawn at (Pa)."""


def rpm_to_omega(rpm: float) -> float:
    """Engine speed rev/min → rad/s."""
    return rpm * TWO_PI / 60.0


def omega_to_rpm(omega: float) -> float:
    """Engine speed rad/s → rev/min."""
    return omega * 60.0 / TWO_PI


class EnginePhysics:
    """The engine's physical relations over its parameters.

    Parameters
    ----------
    params : MvemParameters
        The engine.

    Attributes
    ----------
    p_amb : float
        Ambient pressure, Pa.
    t_man : float
        Manifold air temperature T_m, K.
    vd, vm : float
        Displacement V_d and manifold volume V_m, m³.
    c_man : float
        R·T_m/V_m: manifold pressure per mg of manifold air, Pa/mg.
    q_coeff : float
        V_d/(4π·R·T_m): cylinder air per crank radian per Pa of η_vol·p_m, mg/(rad·Pa).
    torque_per_pa : float
        V_d/(4π): mean torque per Pa of mean effective pressure, N·m/Pa.
    hu : float
        Lower heating value H_u, J/mg.
    """

    def __init__(self, params: MvemParameters) -> None:
        p = params
        self.params = params
        self.p_amb = p.ambient.pressure_kpa * 1e3
        self.t_man = p.manifold.temperature_k or p.ambient.temperature_k
        self.vd = p.geometry.displacement_m3
        self.vm = p.manifold.volume_l * 1e-3
        self.c_man = R_AIR * self.t_man / self.vm * 1e-6
        self.q_coeff = self.vd / (FOUR_PI * R_AIR * self.t_man) * 1e6
        self.torque_per_pa = self.vd / FOUR_PI
        self.hu = p.combustion.heating_value_mj_per_kg

    # -- breathing ----------------------------------------------------------------------
    def exhaust_pressure(self, p_man: float, rpm: float) -> float:
        """p_e, Pa: ambient plus a quadratic restriction in the flow ∝ p_m·N."""
        b = self.params.breathing
        x = p_man / self.p_amb * rpm / b.rpm_rated
        return self.p_amb + b.exhaust_dp_rated_kpa * 1e3 * x * x

    def eta_n(self, rpm: float) -> float:
        """Speed factor η_N(N) of the volumetric efficiency, –."""
        b = self.params.breathing
        dn = (rpm - b.rpm_peak) / 1000.0
        return max(b.eta_peak - b.speed_curvature * dn * dn, b.eta_n_min)

    def volumetric_efficiency(self, p_man: float, rpm: float) -> float:
        """η_vol(p_m, N), –."""
        p_man = max(p_man, 1.0)
        b = self.params.breathing
        rc = self.params.geometry.compression_ratio
        w = math.pow(self.exhaust_pressure(p_man, rpm) / p_man, 1.0 / b.polytropic_exponent)
        return max(self.eta_n(rpm) * (rc - w) / (rc - 1.0), 0.0)

    def cylinder_flow(self, p_man: float, rpm: float) -> tuple[float, float]:
        """Cylinder air per crank radian q_cyl (mg/rad) and ∂q_cyl/∂p_m (mg/(rad·Pa))."""
        p = max(p_man, 1.0)
        b = self.params.breathing
        rc = self.params.geometry.compression_ratio
        n = b.polytropic_exponent
        pe = self.exhaust_pressure(p, rpm)
        x = rpm / b.rpm_rated / self.p_amb
        dpe = 2.0 * b.exhaust_dp_rated_kpa * 1e3 * x * x * p
        u = pe / p
        w = u ** (1.0 / n)
        if w >= rc:
            return 0.0, 0.0
        du = (dpe * p - pe) / (p * p)
        dw = w / (n * u) * du
        en = self.eta_n(rpm) / (rc - 1.0)
        g = en * (rc - w) * p
        dg = en * (rc - w - p * dw)
        return self.q_coeff * g, self.q_coeff * dg

    def cylinder_air(self, p_man: float, rpm: float) -> float:
        """Air drawn by one segment at constant p_m, mg."""
        return math.pi * self.cylinder_flow(p_man, rpm)[0]

    def tau_f(self, p_man: float) -> float:
        """Puddle evaporation time constant τ_f(p_m), s."""
        f = self.params.fuel
        p_ref = f.tau_f_p_ref_kpa * 1e3
        return f.tau_f_s * math.pow(max(p_man, 1e3) / p_ref, f.tau_f_pressure_exponent)

    # -- torque -------------------------------------------------------------------------
    def eta_lambda(self, lam: float) -> float:
        """η_λ = λ·τ(λ)/τ(1), –."""
        c = self.params.combustion

        def tq(x: float) -> float:
            return max(1.0 - c.lambda_curvature * (x - c.lambda_peak) ** 2, 0.0)

        return lam * tq(lam) / tq(1.0)

    def eta_load(self, p_man: float) -> float:
        """η_load = 1 − c_p·(1 − p_m/p_amb)², –."""
        c = self.params.combustion
        x = 1.0 - min(p_man / self.p_amb, 1.0)
        return 1.0 - c.load_coefficient * x * x

    def indicated_efficiency(self, p_man: float, lam: float, rpm: float, spark_deg: float) -> float:
        """η_i of a charge drawn at ``p_man`` (Pa), burnt at ``lam``, ``rpm`` and spark
        advance ``spark_deg`` (deg BTDC), –."""
        c = self.params.combustion
        eta_w = 1.0 - c.speed_coefficient * math.log(rpm / c.rpm_optimum) ** 2
        eta_s = 1.0 - c.spark_loss_per_deg2 * (spark_deg - c.mbt_deg) ** 2
        eta = c.eta_max * eta_w * self.eta_load(p_man) * self.eta_lambda(lam) * eta_s
        return max(eta, 0.0)

    def spark_for_efficiency(self, efficiency: float, base_deg: float) -> float:
        """The spark advance (deg BTDC) whose ignition efficiency is ``efficiency`` times
        that of ``base_deg``: the torque–ignition curve ``η_θ = 1 − c_θ(θ − θ_MBT)²``
        solved on its retarded side, no later than ``spark_retard_max_deg`` after the base.

        ``efficiency`` ≥ 1 (or an engine without spark sensitivity, c_θ = 0) leaves the
        base spark.
        """
        c = self.params.combustion
        latest = base_deg - c.spark_retard_max_deg
        if efficiency >= 1.0 or c.spark_loss_per_deg2 <= 0.0:
            return base_deg
        eta_base = 1.0 - c.spark_loss_per_deg2 * (base_deg - c.mbt_deg) ** 2
        wanted = max(efficiency, 0.0) * eta_base
        theta = c.mbt_deg - math.sqrt(max(1.0 - wanted, 0.0) / c.spark_loss_per_deg2)
        return max(min(theta, base_deg), latest)

    def charge_torque(self, charge: Charge, rpm: float, spark_deg: float) -> float:
        """Gross indicated torque of a charge (air mg, fuel mg, p_m Pa), N·m."""
        m_a, m_f, p_man = charge
        if m_f <= 0.0:
            return 0.0
        lam = m_a / (AFR_STOICH * m_f)
        return self.hu / math.pi * self.indicated_efficiency(p_man, lam, rpm, spark_deg) * m_f

    # -- losses and load ----------------------------------------------------------------
    def friction_torque(self, rpm: float, indicated_nm: float) -> float:
        """Friction torque (incl. accessories) from the ETH correlation, N·m."""
        f = self.params.friction
        g = self.params.geometry
        cm = g.mean_piston_speed(rpm)
        imep = max(indicated_nm, 0.0) / self.torque_per_pa
        fmep = f.aux_factor * (
            (f.base_bar + f.speed_bar * math.pow(cm, f.speed_exponent)) * 1e5 + f.load_factor * imep
        )
        fmep *= math.sqrt(f.reference_bore_mm / g.bore_mm)
        return fmep * self.torque_per_pa

    def pumping_torque(self, p_man: float, rpm: float) -> float:
        """Pumping torque (p_e − p_m)·V_d/(4π), N·m."""
        return (self.exhaust_pressure(p_man, rpm) - p_man) * self.torque_per_pa

    def road_load_torque(self, rpm: float) -> float:
        """Vehicle road load referred to the crankshaft, N·m (vehicle mode)."""
        v = self.params.load.vehicle
        ratio = v.gear_ratio * v.final_drive
        speed = rpm_to_omega(rpm) * v.wheel_radius_m / ratio  # m/s
        grade = math.atan(v.grade_percent / 100.0)
        force = v.mass_kg * 9.81 * (v.rolling_coefficient * math.cos(grade) + math.sin(grade))
        force += 0.5 * v.air_density * v.drag_area_m2 * speed * speed
        return force * v.wheel_radius_m / (ratio * v.driveline_efficiency)

    def vehicle_inertia(self) -> float:
        """Vehicle and wheels referred to the crankshaft, kg·m² (0 unless vehicle mode)."""
        if self.params.load.kind != "vehicle":
            return 0.0
        v = self.params.load.vehicle
        ratio = v.gear_ratio * v.final_drive
        return (v.mass_kg * v.wheel_radius_m**2 + v.wheel_inertia_kgm2) / ratio**2


class DemPhysics(EnginePhysics):
    """The engine of the DEM mode: η_vol and η_i frozen, torque linear in the fuel.

    Parameters
    ----------
    params : MvemParameters
        The engine (the DEM mode's: fixed speed, ideal sensors, one sub-step).
    dem : DemParameters
        The DEM the plant reproduces (F, K, η, H_u, d, AFR).
    eta_vol : float
        The constant volumetric efficiency, ``4·X·V_m/V_d`` so that eq. 2's X results, –.
    """

    def __init__(self, params: MvemParameters, dem: DemParameters, eta_vol: float) -> None:
        super().__init__(params)
        self.dem = dem
        self.eta_vol = eta_vol

    def volumetric_efficiency(self, p_man: float, rpm: float) -> float:
        """The constant η_vol, –."""
        return self.eta_vol

    def cylinder_flow(self, p_man: float, rpm: float) -> tuple[float, float]:
        """Linear cylinder flow q_cyl = c·p_m (mg/rad) and its slope c (mg/(rad·Pa))."""
        c = self.q_coeff * self.eta_vol
        return c * p_man, c

    def indicated_efficiency(self, p_man: float, lam: float, rpm: float, spark_deg: float) -> float:
        """The DEM's η, –."""
        return self.dem.eta

    def charge_torque(self, charge: Charge, rpm: float, spark_deg: float) -> float:
        """Eq. 3: torque per fuel times the charge's fuel (any sign), N·m."""
        return self.dem.torque_per_fuel * charge[1]
