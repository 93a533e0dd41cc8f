"""The disturbance observer loop in the frequency domain (eq. 8, 11, 12).

With ``G_nom = z⁻ᵈ G̃_nom``, ``G_act = G_nom (1 + Δ)`` and the loop delay ``L`` (the paper's
``d``; ``d + 1`` when the command for stroke k+1 is computed at crank event k, as on the bus),

    G_DOB = G_act·G_nom / ((1 − Q z⁻ᴸ)·G_nom + Q z⁻ᴸ·G_act) = G_act / (1 + Q z⁻ᴸ Δ).

The loop is robustly stable by the small gain theorem if ``sup |Q Δ| < 1``; the exact
test is that the roots of

    P = Q_den·Ñ_nom·D̃_act + Q_num·z⁻ᴸ·(Ñ_act·D̃_nom − Ñ_nom·D̃_act)

lie inside the unit circle (with ``G̃ = Ñ/D̃``, and a minimum-phase nominal model, whose
inverse the observer runs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecu.lti import TransferFunction
from ecu.lti.tf import poly_roots_z
from ecu.model import DemParameters

PAPER_BANDWIDTH = 0.05 * np.pi
"""Required bandwidth of §4.2, rad/stroke (1.25 Hz at 1500 rpm)."""


def frequency_grid(n: int = 2048, w_min: float = 1e-3 * np.pi) -> NDArray[np.float64]:
    """Log-spaced angular frequencies in (0, π] rad/stroke, π included."""
    return np.geomspace(w_min, np.pi, n)


def db(x: NDArray[np.complex128] | complex | float) -> NDArray[np.float64]:
    """20·log10|x|, floored at −240 dB (an exact zero, e.g. Δ = 0, stays finite)."""
    return np.asarray(20.0 * np.log10(np.maximum(np.abs(x), 1e-12)), dtype=float)


@dataclass(frozen=True)
class DobLoop:
    """The DOB loop for one nominal and one actual LTI DEM.

    Parameters
    ----------
    nominal, actual : DemParameters
        Nominal model (must be minimum phase) and actual plant. Their delays must agree,
        and they must have the same number of cylinders (``study.loop_for`` checks that).
    q : TransferFunction
        Q filter.
    loop_delay : int
        L in ``Q z⁻ᴸ``: the nominal delay d plus the command transport delay (strokes).
    """

    nominal: DemParameters
    actual: DemParameters
    q: TransferFunction
    loop_delay: int

    def response(self, w: NDArray[np.float64]) -> dict[str, NDArray[np.complex128]]:
        """Frequency responses at ``w`` (rad/stroke): G_nom, G_act, delta, q_delta, G_DOB."""
        g_nom = self.nominal.tf().freqresp(w)
        g_act = self.actual.tf().freqresp(w)
        q = self.q.freqresp(w)
        zl = np.exp(-1j * w * self.loop_delay)
        delta = g_act / g_nom - 1.0
        g_dob = g_act / (1.0 + q * zl * delta)
        return {
            "G_nom": g_nom,
            "G_act": g_act,
            "delta": delta,
            "q_delta": q * delta,
            "G_DOB": g_dob,
        }

    def characteristic_polynomial(self) -> NDArray[np.float64]:
        """P(z⁻¹) above, coefficients of increasing powers of z⁻¹."""
        n_nom, d_nom = self._num_den(self.nominal)
        n_act, d_act = self._num_den(self.actual)
        qn, qd = self.q.num, self.q.den
        P = np.polynomial.polynomial
        cross = P.polysub(np.convolve(n_act, d_nom), np.convolve(n_nom, d_act))
        delayed = np.concatenate([np.zeros(self.loop_delay), np.convolve(qn, cross)])
        return np.asarray(
            P.polyadd(np.convolve(qd, np.convolve(n_nom, d_act)), delayed), dtype=float
        )

    @staticmethod
    def _num_den(p: DemParameters) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        g = p.undelayed_tf()
        return g.num, g.den

    def closed_loop_poles(self) -> NDArray[np.complex128]:
        """Roots in z of the characteristic polynomial."""
        return poly_roots_z(self.characteristic_polynomial())

    def closed_loop_spectral_radius(self) -> float:
        """Largest closed-loop pole magnitude; < 1 means the loop is stable."""
        p = self.closed_loop_poles()
        return float(np.max(np.abs(p))) if p.size else 0.0

    def tracking_tf(self, *, preview: bool, transport_delay: int) -> TransferFunction:
        """Reference → torque with the feed-forward G̃_nom⁻¹ in front of the loop (Fig. 7).

        With preview the feed-forward is fed r[k+d] and r → y is G_DOB·G̃_nom⁻¹·z^{d};
        without, it is fed the latest reference and r → y is ``G_DOB·G̃_nom⁻¹·z^{−λ}``.
        Returned as a rational function for time-domain checks.
        """
        g_act = self.actual.undelayed_tf()
        _n_nom, d_nom = self._num_den(self.nominal)
        # G_DOB·G̃_nom⁻¹·z^{d} = z^{-d} G̃_act · Qd Ñ_nom D̃_act/P · D̃_nom/Ñ_nom · z^{d}
        #                     = Ñ_act·Qd·D̃_nom / P
        num = np.convolve(np.convolve(g_act.num, self.q.den), d_nom)
        tf = TransferFunction(num, self.characteristic_polynomial())
        if preview:
            return tf
        return TransferFunction.delay(self.nominal.d + transport_delay) * tf


def sup_abs(values: NDArray[np.complex128], w: NDArray[np.float64]) -> tuple[float, float]:
    """sup |values| on the grid and the frequency where it occurs."""
    mag = np.abs(values)
    i = int(np.argmax(mag))
    return float(mag[i]), float(w[i])
