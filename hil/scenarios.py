"""Torque reference profiles that the TCU asks for, one value per stroke (N·m)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.config import GearshiftConfig, ScenarioConfig


def _ease(n: int) -> NDArray[np.float64]:
    """Raised cosine from 0 to 1 over ``n`` strokes (values at 1/n … 1)."""
    s = np.arange(1, n + 1) / n
    return np.asarray(0.5 - 0.5 * np.cos(np.pi * s), dtype=float)


def gearshift_shape(g: GearshiftConfig, return_strokes: int = 0) -> NDArray[np.float64]:
    """Torque ratio through one 1st → 2nd up-shift (after the paper's Fig. 2).

    Torque phase (the off-going clutch hands over): fall from 1 to ``torque_phase_ratio``;
    inertia phase (the engine is pulled down to the 2nd-gear speed): ease in a quarter of
    the phase to ``inertia_phase_ratio`` and hold; recovery: rise to ``recovery_ratio``.
    With ``return_strokes`` the profile finally eases back to 1 (so shifts can repeat).
    """
    quarter = max(1, g.inertia_phase_strokes // 4)
    tp = 1.0 + (g.torque_phase_ratio - 1.0) * _ease(g.torque_phase_strokes)
    ip_ease = g.torque_phase_ratio + (g.inertia_phase_ratio - g.torque_phase_ratio) * _ease(quarter)
    ip_hold = np.full(max(0, g.inertia_phase_strokes - quarter), g.inertia_phase_ratio)
    rec = g.inertia_phase_ratio + (g.recovery_ratio - g.inertia_phase_ratio) * _ease(
        g.recovery_strokes
    )
    parts = [tp, ip_ease, ip_hold, rec]
    if return_strokes:
        parts.append(g.recovery_ratio + (1.0 - g.recovery_ratio) * _ease(return_strokes))
    return np.concatenate(parts)


def reference_profile(s: ScenarioConfig, n: int) -> NDArray[np.float64]:
    """The torque reference r[0 … n−1], N·m.

    ``sine``: ``torque + amplitude·sin(omega·k)``; ``step``: ``torque`` then
    ``torque + amplitude`` from ``start_stroke``; ``gearshift``: ``torque`` times the
    shift shape from ``start_stroke``, repeated every ``period_strokes`` (0: once);
    ``throttle-step``: constant ``torque`` (the experiment drives the throttle itself).
    """
    k = np.arange(n, dtype=float)
    r = np.full(n, s.torque, dtype=float)
    if s.kind == "sine":
        r += s.amplitude * np.sin(s.omega * k)
    elif s.kind == "step":
        r[s.start_stroke :] += s.amplitude
    elif s.kind == "gearshift":
        g = s.gearshift
        body = g.torque_phase_strokes + g.inertia_phase_strokes + g.recovery_strokes
        period = s.period_strokes
        ret = 0
        if period:
            ret = min(g.recovery_strokes, max(0, period - body - 1))
        shape = gearshift_shape(g, ret)
        starts = [s.start_stroke] if not period else range(s.start_stroke, n, period)
        for k0 in starts:
            seg = shape[: max(0, min(len(shape), n - k0))]
            r[k0 : k0 + len(seg)] = s.torque * seg
            if not period and k0 + len(shape) < n:
                r[k0 + len(shape) :] = s.torque * shape[-1]
    return r
