"""Circular complex interval arithmetic: enclosures of complex values by discs.

A :class:`Disc` ``D(c, r)`` stands for every complex number within ``r`` of ``c``; the
operations return discs that contain every result of the operation on members of the
operands (Gargantini & Henrici, 1972):

* ``D(a, r) ± D(b, s) = D(a ± b, r + s)``
* ``D(a, r)·D(b, s) ⊂ D(ab, |a|s + |b|r + rs)``
* ``1/D(b, s) ⊂ D(1/b, s/(|b|(|b| − s)))`` for ``|b| > s`` (else the whole plane).

Arrays broadcast elementwise, so one call encloses a whole grid of cells. Each result's
radius is padded by a few ulps of its centre, so that the floating-point rounding of the
centre cannot leave the true value outside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

ComplexArray = NDArray[np.complex128]
FloatArray = NDArray[np.float64]

_ULPS = 8.0 * np.finfo(float).eps
"""Relative pad on every radius for the rounding of the centres."""


def _pad(c: ComplexArray, r: FloatArray) -> FloatArray:
    return np.asarray(r + _ULPS * np.abs(c), dtype=float)


@dataclass(frozen=True)
class Disc:
    """``{z : |z − c| ≤ r}``, elementwise over arrays.

    Parameters
    ----------
    c : array of complex
        Centres.
    r : array of float
        Radii (≥ 0; ``inf`` for "anything").
    """

    c: ComplexArray
    r: FloatArray

    @classmethod
    def of(cls, c: ArrayLike, r: ArrayLike = 0.0) -> Disc:
        """A disc from centre(s) and radius (radii); broadcast to a common shape."""
        cc, rr = np.broadcast_arrays(np.asarray(c, dtype=complex), np.asarray(r, dtype=float))
        return cls(np.array(cc, dtype=complex), np.array(rr, dtype=float))

    @classmethod
    def interval(cls, lo: ArrayLike, hi: ArrayLike) -> Disc:
        """The real interval ``[lo, hi]`` as a disc (centre the midpoint)."""
        a = np.asarray(lo, dtype=float)
        b = np.asarray(hi, dtype=float)
        return cls.of(0.5 * (a + b), 0.5 * (b - a))

    def __add__(self, other: Disc | ArrayLike) -> Disc:
        o = other if isinstance(other, Disc) else Disc.of(other)
        c = self.c + o.c
        return Disc(c, _pad(c, self.r + o.r))

    __radd__ = __add__

    def __neg__(self) -> Disc:
        return Disc(-self.c, self.r)

    def __sub__(self, other: Disc | ArrayLike) -> Disc:
        o = other if isinstance(other, Disc) else Disc.of(other)
        return self + (-o)

    def __rsub__(self, other: ArrayLike) -> Disc:
        return Disc.of(other) - self

    def __mul__(self, other: Disc | ArrayLike) -> Disc:
        o = other if isinstance(other, Disc) else Disc.of(other)
        c = self.c * o.c
        with np.errstate(invalid="ignore"):
            r = np.abs(self.c) * o.r + np.abs(o.c) * self.r + self.r * o.r
        return Disc(c, _pad(c, np.where(np.isnan(r), np.inf, r)))

    __rmul__ = __mul__

    def reciprocal(self) -> Disc:
        """``1/D``; the whole plane (``r = inf``) where the disc holds 0."""
        m = np.abs(self.c)
        ok = m > self.r
        safe = np.where(ok, self.c, 1.0)
        c = np.where(ok, 1.0 / safe, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(ok, self.r / (np.where(ok, m, 1.0) * (m - self.r)), np.inf)
        return Disc(c, _pad(c, r))

    def __truediv__(self, other: Disc | ArrayLike) -> Disc:
        o = other if isinstance(other, Disc) else Disc.of(other)
        return self * o.reciprocal()

    def upper(self) -> FloatArray:
        """An upper bound of ``|z|`` over the disc: ``|c| + r``."""
        return np.asarray(np.abs(self.c) + self.r, dtype=float)


def unit_phasor(omega_c: ArrayLike, half_width: ArrayLike, k: float = 1.0) -> Disc:
    """``e^{−jkω}`` for ω within ``half_width`` of ``omega_c``:
    ``|e^{−jkω} − e^{−jkω_c}| = 2|sin(k(ω − ω_c)/2)| ≤ 2 sin(min(k·h, π)/2)``."""
    wc = np.asarray(omega_c, dtype=float)
    h = np.asarray(half_width, dtype=float)
    return Disc.of(np.exp(-1j * k * wc), 2.0 * np.sin(np.minimum(abs(k) * h, np.pi) / 2.0))


def polynomial(coefficients: ArrayLike, omega_c: ArrayLike, half_width: ArrayLike) -> Disc:
    """``Σ_k p_k e^{−jkω}`` (a polynomial in z⁻¹ on the unit circle) for ω within
    ``half_width`` of ``omega_c``; exact coefficients."""
    p = np.atleast_1d(np.asarray(coefficients, dtype=float))
    wc = np.asarray(omega_c, dtype=float)
    h = np.asarray(half_width, dtype=float)
    zinv = np.exp(-1j * wc)
    c = np.polyval(p[::-1], zinv)
    k = np.arange(p.size, dtype=float)
    # |p_k|·|e^{−jkω} − e^{−jkω_c}| summed over k
    spread = 2.0 * np.sin(np.minimum(np.multiply.outer(h, k), np.pi) / 2.0)
    r = spread @ np.abs(p)
    return Disc.of(c, _pad(np.asarray(c, dtype=complex), np.asarray(r, dtype=float)))
