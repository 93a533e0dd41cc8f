"""The DEM's state equations (eq. 1–3) run on a measured air sequence: the simulated torque
of an output-error fit.

One segment of a log is simulated from the steady state of its first air value (nothing is
carried across a gap). The manifold (eq. 2) and the AFR regulator are LTI; the wall film
(eq. 1) is one puddle per cylinder, visited every n strokes, with a retention F that is
either constant or scheduled per stroke from the engine speed, ``F = exp(−4π/(ω_e τ_f))``.
With a constant F this is exactly ``G(z)`` of eq. 4 (the tests compare it with
``DemParameters.tf()`` through ``scipy.signal.lfilter``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter, lfilter_zi

FloatArray = NDArray[np.float64]

F_FLOOR = 1e-3
"""Smallest per-stroke retention the scheduled film recursion uses (a puddle that keeps
0.1 % per cycle is gone; the floor keeps the log-domain scan finite)."""


def retention_from_speed(rpm: FloatArray, tau_f_s: float) -> FloatArray:
    """Puddle retention per engine cycle, ``F = exp(−4π/(ω_e·τ_f))`` (eq. 1).

    Parameters
    ----------
    rpm : ndarray
        Engine speed, rev/min.
    tau_f_s : float
        Film evaporation time constant τ_f, s.
    """
    omega = np.maximum(np.asarray(rpm, dtype=float), 1.0) * (2.0 * math.pi / 60.0)
    return np.asarray(np.exp(-4.0 * math.pi / (omega * tau_f_s)), dtype=float)


def linear_recurrence(a: FloatArray, b: FloatArray, x0: FloatArray, chunk: int = 32) -> FloatArray:
    """States of ``x[j+1] = a[j]·x[j] + b[j]`` before each step, rows independent.

    Vectorised: within chunks of ``chunk`` steps the closed form
    ``x = exp(S)·(x_start + Σ b·exp(−S))`` (S the running sum of log a) is evaluated with
    cumulative sums, and only the chunk starts are carried in a loop.

    Parameters
    ----------
    a : ndarray, shape (m, J)
        Coefficients, clipped to ``[F_FLOOR, 1]``.
    b : ndarray, shape (m, J)
        Inputs.
    x0 : ndarray, shape (m,)
        Initial states.

    Returns
    -------
    ndarray, shape (m, J)
        ``x[:, j]``, the state before step j (``x[:, 0] = x0``).
    """
    m, J = a.shape
    if J == 0:
        return np.zeros((m, 0))
    nch = -(-J // chunk)
    pad = nch * chunk - J
    la = np.log(np.clip(a, F_FLOOR, 1.0))
    la = np.pad(la, ((0, 0), (0, pad))).reshape(m, nch, chunk)
    bb = np.pad(b, ((0, 0), (0, pad))).reshape(m, nch, chunk)
    S = np.cumsum(la, axis=-1)  # log of a[0]·…·a[i] within the chunk
    P = np.exp(S)
    Y = P * np.cumsum(bb * np.exp(-S), axis=-1)  # state after step i, zero chunk start
    starts = np.empty((m, nch))
    s = np.asarray(x0, dtype=float).copy()
    for c in range(nch):
        starts[:, c] = s
        s = P[:, c, -1] * s + Y[:, c, -1]
    after = (Y + P * starts[:, :, None]).reshape(m, nch * chunk)[:, :J]
    return np.concatenate([np.asarray(x0, dtype=float)[:, None], after[:, :-1]], axis=1)


def simulate_segment(
    air_mg: FloatArray,
    *,
    X: float,
    K: float,
    F: float | FloatArray,
    eta: float,
    d: int,
    Hu: float,
    afr: float,
    cylinders: int,
    offset: float = 0.0,
) -> FloatArray:
    """Torque of the DEM driven by ``air_mg``, from the steady state of ``air_mg[0]``.

    Parameters
    ----------
    air_mg : ndarray
        Throttle air per stroke m_at[k], mg.
    X, K, eta : float
        Manifold filling ratio, fuel adhesion, indicated efficiency (eq. 1–3).
    F : float or ndarray
        Puddle retention per cycle: one value, or one per stroke (speed scheduling).
    d : int
        Combustion delay, strokes (≥ 1).
    Hu : float
        Heating value, MJ/kg (= J/mg).
    afr : float
        Air/fuel ratio of the AFR regulator.
    cylinders : int
        n: the puddle of a cylinder recurs every n strokes; a segment spans 4π/n rad.
    offset : float
        Torque added to every stroke (friction and pumping of a brake-torque log), N·m.

    Returns
    -------
    ndarray
        T[k], N·m, same length as ``air_mg``.
    """
    u = np.asarray(air_mg, dtype=float)
    N = u.size
    if N == 0:
        return np.zeros(0)
    n = cylinders
    u0 = float(u[0])
    # eq. 2, from m_a[−1] = u0: lfilter's state for y[k] = b0·u[k] + y[k−1]/(1+X)
    p = 1.0 / (1.0 + X)
    m_a, _ = lfilter([X * p], [1.0, -p], u, zi=[u0 * p])
    m_fi = m_a / afr
    m_fi0 = u0 / afr
    if np.ndim(F) == 0:
        f = float(F)
        gap = [0.0] * (n - 1)
        num = np.array([1.0 - K, *gap, -(f - K)])
        den = np.array([1.0, *gap, -f])
        m_f, _ = lfilter(num, den, m_fi, zi=lfilter_zi(num, den) * m_fi0)
    else:
        Fk = np.clip(np.asarray(F, dtype=float), F_FLOOR, 1.0 - 1e-12)
        J = -(-N // n)
        pad = J * n - N
        # one row per puddle: strokes s, s+n, s+2n, …
        a = np.pad(Fk, (0, pad), constant_values=1.0).reshape(J, n).T
        mm = np.pad(m_fi, (0, pad)).reshape(J, n).T
        x0 = np.full(n, K * m_fi0 / (1.0 - Fk[0]))
        puddle = linear_recurrence(a, K * mm, x0)
        m_f = ((1.0 - a) * puddle + (1.0 - K) * mm).T.reshape(J * n)[:N]
    tpf = Hu * eta * n / (4.0 * math.pi)  # torque per mg of fuel burnt in a segment
    y = np.empty(N)
    y[:d] = tpf * m_fi0
    y[d:] = tpf * m_f[: N - d]
    return y + offset
