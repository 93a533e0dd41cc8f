"""The 95 % half-widths of a least-squares fit from its Jacobian: the statistical one,
``1.96·sqrt(diag(s²(JᵀJ)⁻¹))``, and the worst case of a quantised output."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["Z95", "jacobian_half_widths", "quantisation_half_widths"]

FloatArray = NDArray[np.float64]

Z95 = 1.959963984540054
"""Two-sided 95 % quantile of the standard normal distribution."""


def jacobian_half_widths(J: FloatArray, residual: FloatArray) -> FloatArray:
    """1.96·σ from ``s²(JᵀJ)⁻¹``; inf for a direction the data do not determine."""
    n, p = J.shape
    s2 = float(residual @ residual) / max(1, n - p)
    norms = np.linalg.norm(J, axis=0)
    out = np.full(p, np.inf)
    live = norms > 1e-12 * max(1.0, float(norms.max(initial=0.0)))
    if not np.any(live):
        return out
    Js = J[:, live] / norms[live]
    _, sv, Vt = np.linalg.svd(Js, full_matrices=False)
    tiny = sv < 1e-9 * sv[0]
    with np.errstate(divide="ignore"):
        inv2 = np.where(tiny, np.inf, 1.0 / np.maximum(sv, 1e-300) ** 2)
    V = Vt.T
    # a parameter that takes part in an undetermined direction is undetermined
    var = np.array(
        [
            np.sum(np.where(np.abs(V[i]) > 1e-6, V[i] ** 2 * inv2, 0.0))
            if not np.any(tiny & (np.abs(V[i]) > 1e-3))
            else np.inf
            for i in range(V.shape[0])
        ]
    )
    out[live] = Z95 * np.sqrt(s2 * var) / norms[live]
    return out


def quantisation_half_widths(J: FloatArray, q: float) -> FloatArray:
    """Worst case of a rounding error |e| ≤ q/2 per stroke on the least-squares estimate:
    ``δθ = (JᵀJ)⁻¹Jᵀe``, so ``|δθ_i| ≤ q/2·‖row i of (JᵀJ)⁻¹Jᵀ‖₁``."""
    if q <= 0.0:
        return np.zeros(J.shape[1])
    return np.asarray(0.5 * q * np.abs(np.linalg.pinv(J)).sum(axis=1), dtype=float)
