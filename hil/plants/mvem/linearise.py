"""Small-signal analysis of the mean-value engine model: the DEM it looks like locally.

The plant's :meth:`~hil.plants.mvem.plant.MvemPlant.local_model` and
:meth:`~hil.plants.mvem.plant.MvemPlant.linearize` delegate here. The manifold's pole per
segment is linearised with the *incremental* volumetric efficiency ∂(η_vol·p_m)/∂p_m,
not the η_vol of eq. 2's ``X = η_vol·V_d/(4·V_m)``; the film's F and K and the efficiency
η are mapped onto the torque-equivalent DEM (eq. 1–3) as derived in :func:`local_model`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu.model import AFR_STOICH, DemParameters
from hil.plants.mvem.physics import FOUR_PI, DemPhysics, EnginePhysics, rpm_to_omega
from hil.plants.mvem.steady import SteadyPoint, SteadyStates


@dataclass(frozen=True)
class LocalModel:
    """The DEM that a small-signal analysis of the MVEM gives at one operating point.

    Attributes
    ----------
    dem : DemParameters
        Torque-equivalent DEM parameters (what :meth:`MvemPlant.linearize` returns).
    point : SteadyPoint
        The operating point.
    eta_vol : float
        Volumetric efficiency η_vol, –.
    x_geometric : float
        ``η_vol·V_d/(4·V_m)``, the paper's definition of X, –.
    x_continuous : float
        Per-segment pole rate of the linearised manifold, ``π·R·T_m/V_m·∂q_cyl/∂p``, –.
    tau_f_s : float
        Puddle evaporation time constant, s.
    k_film : float
        The film's K (fuel mass that lands in the puddle).
    k_film_effective : float
        K plus the adhesion-like effect of τ_f(p_m) (the puddle grows with the load), –.
    lambda_elasticity : float
        s = d ln η_λ / d ln λ at the regulated λ, –.
    load_elasticity : float
        e_p = d ln η_load / d ln m_a, –.
    eta : float
        Indicated efficiency at the point, –.
    """

    dem: DemParameters
    point: SteadyPoint
    eta_vol: float
    x_geometric: float
    x_continuous: float
    tau_f_s: float
    k_film: float
    k_film_effective: float
    lambda_elasticity: float
    load_elasticity: float
    eta: float


def local_model(
    physics: EnginePhysics, steady: SteadyStates, spark_deg: float, rpm: float, air_mg: float
) -> LocalModel:
    """Small-signal DEM of the MVEM at (``rpm``, ``air_mg``), with the details.

    * X: the linearised manifold pole per segment, ``X_c = π·R·T_m/V_m·∂q_cyl/∂p`` (the
      *incremental* volumetric efficiency, larger than η_vol because η_vol rises with
      p_m), mapped onto eq. 2's pole, ``1/(1+X) = exp(−X_c)``.
    * F = exp(−4π/(ω·τ_f(p_m))).
    * K, η: torque depends on the charge's fuel *and* air: near λ = 1 a rich charge
      does not burn its extra fuel. With s = d ln η_λ/d ln λ and e_p = d ln η_load/d ln m_a,
      ``δT/T = (1−s)·δm_f/m_f + (s + e_p)·δm_a/m_a``; eq. 1 is affine in K, so this is
      exactly a DEM with ``K = K'·(1−s)/(1+e_p)`` and ``η = η_i·(1+e_p)``, where
      ``K' = K·(1 + m_a/(1−F)·∂F/∂m_a)`` adds the puddle growth that τ_f(p_m) causes.

    Input of the DEM is the throttle air that actually flows (after the ETC).

    Parameters
    ----------
    physics : EnginePhysics
        The engine's relations (:class:`DemPhysics`: the DEM mode's own DEM).
    steady : SteadyStates
        Its steady states.
    spark_deg : float
        Spark advance, deg BTDC.
    rpm : float
        Engine speed, rev/min (DEM mode: its frozen speed, whatever ``rpm``).
    air_mg : float
        Steady throttle air, mg per segment.
    """
    if isinstance(physics, DemPhysics):
        pt = steady.for_air(air_mg, rpm_to_omega(rpm), spark_deg)
        dp_ = physics.dem
        return LocalModel(
            dem=dp_,
            point=pt,
            eta_vol=physics.eta_vol,
            x_geometric=dp_.X,
            x_continuous=math.log1p(dp_.X),
            tau_f_s=math.inf,
            k_film=dp_.K,
            k_film_effective=dp_.K,
            lambda_elasticity=0.0,
            load_elasticity=0.0,
            eta=dp_.eta,
        )
    params = physics.params
    omega = rpm_to_omega(rpm)
    pt = steady.for_air(air_mg, omega, spark_deg)
    p_man = pt.manifold_pressure_pa
    q, dq = physics.cylinder_flow(p_man, rpm)
    eta_vol = physics.volumetric_efficiency(p_man, rpm)
    x_geom = eta_vol * physics.vd / (4.0 * physics.vm)
    x_c = math.pi * physics.c_man * dq
    tau = physics.tau_f(p_man)
    F = math.exp(-FOUR_PI / (omega * tau))
    lam0 = params.fuel.afr / AFR_STOICH
    h = 1e-5
    s = math.log(
        physics.eta_lambda(lam0 * (1 + h)) / physics.eta_lambda(lam0 * (1 - h))
    ) / math.log((1 + h) / (1 - h))
    dp = p_man * 1e-6
    dln_eta_dp = math.log(physics.eta_load(p_man + dp) / physics.eta_load(p_man - dp)) / (2.0 * dp)
    e_p = dln_eta_dp * q / dq if dq > 0 else 0.0
    eta = physics.indicated_efficiency(p_man, lam0, rpm, spark_deg)
    # τ_f(p_m) makes F depend on the charge: δF = F·(−ln F)·n_τ·δp/p. The puddle then
    # stores (releases) extra fuel when the load rises (falls), an extra adhesion
    # K_p = K·m_a/(1−F)·∂F/∂m_a, in the same DEM form (quasi-static in p).
    k_film = params.fuel.K
    n_tau = params.fuel.tau_f_pressure_exponent if p_man > 1e3 else 0.0
    dF_dp = F * (-math.log(F)) * n_tau / p_man if F > 0.0 else 0.0
    k_p = k_film * (q / dq) * dF_dp / (1.0 - F) if dq > 0 else 0.0
    dem = DemParameters(
        K=min(max((k_film + k_p) * (1.0 - s) / (1.0 + e_p), 0.0), 1.0),
        F=F,
        X=math.expm1(x_c),
        eta=min(eta * (1.0 + e_p), 1.0),
        Hu=physics.hu,
        d=params.combustion.delay_strokes,
        afr=params.fuel.afr,
    )
    return LocalModel(dem, pt, eta_vol, x_geom, x_c, tau, k_film, k_film + k_p, s, e_p, eta)
