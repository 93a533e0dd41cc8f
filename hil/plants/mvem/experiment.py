"""The paper's throttle step (§5.2, Fig. 9–10) on the mean-value engine model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hil.plants.mvem.plant import MvemPlant


@dataclass(frozen=True)
class ThrottleStepResult:
    """Per-stroke series of :func:`throttle_step_experiment` (index = stroke k).

    Attributes
    ----------
    k : ndarray of int
        Stroke index.
    throttle_angle_deg : ndarray
        Plate angle at the end of the segment, deg.
    throttle_air_mg, throttle_air_true_mg : ndarray
        Measured and true throttle air per segment, mg.
    torque_nm, torque_true_nm : ndarray
        Measured and true mean indicated torque per segment, N·m.
    cylinder_air_mg : ndarray
        True cylinder air per segment, mg.
    manifold_pressure_kpa : ndarray
        Manifold pressure at the end of the segment, kPa.
    rpm : ndarray
        Mean engine speed per segment, rev/min.
    lambda_ : ndarray
        λ of the charge burnt in the segment, –.
    step_at : int
        Stroke of the step.
    """

    k: NDArray[np.int_]
    throttle_angle_deg: NDArray[np.float64]
    throttle_air_mg: NDArray[np.float64]
    throttle_air_true_mg: NDArray[np.float64]
    torque_nm: NDArray[np.float64]
    torque_true_nm: NDArray[np.float64]
    cylinder_air_mg: NDArray[np.float64]
    manifold_pressure_kpa: NDArray[np.float64]
    rpm: NDArray[np.float64]
    lambda_: NDArray[np.float64]
    step_at: int


def throttle_step_experiment(
    plant: MvemPlant | None = None,
    *,
    angle_from_deg: float = 5.0,
    angle_to_deg: float = 7.5,
    step_at: int = 520,
    strokes: int = 2000,
) -> ThrottleStepResult:
    """The paper's experiment (§5.2, Fig. 9–10): throttle 5° → 7.5° at 1500 rpm.

    The plant starts in steady state at ``angle_from_deg``; at stroke ``step_at`` the
    throttle set-point steps to ``angle_to_deg``.

    Parameters
    ----------
    plant : MvemPlant, optional
        The engine; default the 2AZ-FE class set on the dyno at 1500 rpm.
    angle_from_deg, angle_to_deg : float
        Throttle angles before and after the step, deg.
    step_at : int
        Stroke of the step.
    strokes : int
        Length of the run, strokes.

    Returns
    -------
    ThrottleStepResult
        Per-stroke arrays (throttle air, indicated torque, …).
    """
    if plant is None:
        plant = MvemPlant.from_file()
    if not 0 <= step_at <= strokes:
        raise ValueError("step_at must lie within [0, strokes]")
    plant.reset_steady_angle(angle_from_deg)
    cols: dict[str, list[float]] = {
        name: [] for name in ("angle", "air", "air_true", "tq", "tq_true", "cyl", "p", "rpm", "lam")
    }
    for k in range(strokes):
        s = plant.step_throttle_angle(angle_from_deg if k < step_at else angle_to_deg)
        cols["angle"].append(plant.throttle_angle_deg)
        cols["air"].append(s.air)
        cols["air_true"].append(plant.last_true_air)
        cols["tq"].append(s.torque)
        cols["tq_true"].append(plant.last_true_torque)
        cols["cyl"].append(plant.last_cylinder_air)
        cols["p"].append(plant.manifold_pressure * 1e-3)
        cols["rpm"].append(s.rpm)
        cols["lam"].append(plant.last_lambda)

    def arr(name: str) -> NDArray[np.float64]:
        return np.asarray(cols[name], dtype=np.float64)

    return ThrottleStepResult(
        k=np.arange(strokes),
        throttle_angle_deg=arr("angle"),
        throttle_air_mg=arr("air"),
        throttle_air_true_mg=arr("air_true"),
        torque_nm=arr("tq"),
        torque_true_nm=arr("tq_true"),
        cylinder_air_mg=arr("cyl"),
        manifold_pressure_kpa=arr("p"),
        rpm=arr("rpm"),
        lambda_=arr("lam"),
        step_at=step_at,
    )
