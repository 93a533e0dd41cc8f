"""Crank-angle resampling: a time-based recording onto crank events.

The engine speed, linear between samples, is integrated to crank angle (trapezoid: exact for
that speed); a crank event falls every ``360°·(strokes_per_cycle/2)/cylinders`` (720°/n for
a four-stroke) and its time is the root of the quadratic angle within its sample interval.
Stroke k is the segment between event k and event k+1 of that grid (``t_s`` is the later
one). Each quantity is either interpolated at the stroke's event (``"interpolate"``) or
averaged over its segment (``"mean"``, exact for the piecewise-linear signal); a mass flow
sampled as a mean becomes the air that flowed during the segment. The optional quantities
and extra channels may also be held (``"hold"``: the last logged value at or before the
event), the extra channels' default.

Unit conversions: speed rad/s or 1/s → rpm; mass flow g/s or kg/h → mg per stroke (flow /
strokes per second; for the mean, the integral over the segment); relative charge % → mg
with ``full_charge_mg``; torque % → N·m with ``reference_nm``.

A stroke is invalid when its segment touches a sample interval that is a logger dropout
(a step longer than ``max_gap_samples`` nominal periods), where the engine is stopped (a
speed below ``stop_rpm`` at either end) or where speed, air or torque is not finite. The
strokes of a dropout are counted from the speed at either side of it (the trapezoid), but
they get no values: nothing is interpolated across a gap. Valid strokes form segments, runs
of consecutive valid strokes. Everything is vectorised numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from ecu.segments import segments_of
from hil.recording.mapping import CarrySample, ImportMapping
from hil.recording.readers import RecordingError, TimeSeriesTable
from hil.recording.strokelog import StrokeLog

__all__ = [
    "ResampleStats",
    "crank_angle_deg",
    "event_times",
    "resample",
    "segment_mean",
    "value_at",
    "value_held",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

MG_PER_S: Final[dict[str, float]] = {"g/s": 1000.0, "kg/h": 1.0e6 / 3600.0}
"""mg/s per unit of mass flow."""

RPM_PER: Final[dict[str, float]] = {"rpm": 1.0, "rad/s": 60.0 / (2.0 * np.pi), "1/s": 60.0}
"""rev/min per unit of speed."""


def crank_angle_deg(t: FloatArray, rpm: FloatArray) -> FloatArray:
    """Crank angle at the sample times, degrees from the first sample.

    ``θ(t) = ∫ 6·rpm dt`` (6 °/s per rev/min) with the speed linear between samples
    (negative speeds count as 0, so the angle never decreases).
    """
    w = 6.0 * np.maximum(rpm, 0.0)
    out = np.empty(t.size, dtype=np.float64)
    out[0] = 0.0
    np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t), out=out[1:])
    return out


def event_times(t: FloatArray, rpm: FloatArray, step_deg: float) -> FloatArray:
    """Times of the crank events ``θ = m·step_deg``, m = 0, 1, …, M (``t[0]`` first).

    Within a sample interval the angle is quadratic in time (speed linear); each event time
    is its root, solved in the cancellation-free form ``τ = 2Δ / (ω₀ + √(ω₀² + 2aΔ))``.

    Parameters
    ----------
    t : ndarray
        Sample times, s, increasing (finite speed at every sample).
    rpm : ndarray
        Engine speed, rev/min.
    step_deg : float
        Crank angle between events, degrees.
    """
    theta = crank_angle_deg(t, rpm)
    m = int(np.floor(theta[-1] / step_deg))
    target = step_deg * np.arange(1, m + 1, dtype=np.float64)
    i = np.clip(np.searchsorted(theta, target, side="left"), 1, t.size - 1)
    j = i - 1
    h = t[i] - t[j]
    w0 = 6.0 * np.maximum(rpm[j], 0.0)
    w1 = 6.0 * np.maximum(rpm[i], 0.0)
    acc = (w1 - w0) / h
    d = target - theta[j]
    root = np.sqrt(np.maximum(w0 * w0 + 2.0 * acc * d, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(w0 + root > 0.0, 2.0 * d / (w0 + root), h)
    out = np.empty(m + 1, dtype=np.float64)
    out[0] = t[0]
    out[1:] = t[j] + np.clip(tau, 0.0, h)
    return out


def _span(t: FloatArray, a: FloatArray, b: FloatArray) -> tuple[IntArray, IntArray]:
    """First and last sample interval that the segments [a, b] touch."""
    last = t.size - 2
    ja = np.clip(np.searchsorted(t, a, side="right") - 1, 0, last)
    jb = np.clip(np.searchsorted(t, b, side="left") - 1, 0, last)
    return ja, jb


def _count_in_span(flags: NDArray[np.bool_], ja: IntArray, jb: IntArray) -> NDArray[np.int64]:
    """How many flagged sample intervals each segment touches."""
    cum = np.zeros(flags.size + 1, dtype=np.int64)
    np.cumsum(flags, out=cum[1:])
    return cum[jb + 1] - cum[ja]


def _bad_intervals(y: FloatArray) -> NDArray[np.bool_]:
    fin = np.isfinite(y)
    return ~(fin[:-1] & fin[1:])


def value_at(t: FloatArray, y: FloatArray, b: FloatArray) -> FloatArray:
    """``y`` linearly interpolated at the times ``b`` (NaN where a neighbour is NaN)."""
    out = np.interp(b, t, y)
    _, jb = _span(t, b, b)
    out[_bad_intervals(y)[jb]] = np.nan
    return out


def _integral_at(t: FloatArray, y: FloatArray, cum: FloatArray, x: FloatArray) -> FloatArray:
    j = np.clip(np.searchsorted(t, x, side="right") - 1, 0, t.size - 2)
    h = t[j + 1] - t[j]
    tau = x - t[j]
    return cum[j] + y[j] * tau + 0.5 * (y[j + 1] - y[j]) / h * tau * tau


def segment_integral(t: FloatArray, y: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """``∫ y dt`` over each [a, b] of the piecewise-linear ``y`` (NaN if it touches a NaN)."""
    y0 = np.where(np.isfinite(y), y, 0.0)
    cum = np.empty(t.size, dtype=np.float64)
    cum[0] = 0.0
    np.cumsum(0.5 * (y0[1:] + y0[:-1]) * np.diff(t), out=cum[1:])
    out = _integral_at(t, y0, cum, b) - _integral_at(t, y0, cum, a)
    ja, jb = _span(t, a, b)
    out[_count_in_span(_bad_intervals(y), ja, jb) > 0] = np.nan
    return out


def segment_mean(t: FloatArray, y: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Time mean of the piecewise-linear ``y`` over each [a, b] (NaN if it touches a NaN)."""
    return segment_integral(t, y, a, b) / (b - a)


def value_held(t: FloatArray, y: FloatArray, b: FloatArray) -> FloatArray:
    """The last sample of ``y`` at or before each time ``b`` (zero-order hold)."""
    i = np.clip(np.searchsorted(t, b, side="right") - 1, 0, t.size - 1)
    return np.asarray(y[i], dtype=np.float64)


def _sample(
    t: FloatArray, y: FloatArray, a: FloatArray, b: FloatArray, how: CarrySample
) -> FloatArray:
    if how == "interpolate":
        return value_at(t, y, b)
    if how == "hold":
        return value_held(t, y, b)
    return segment_mean(t, y, a, b)


@dataclass(frozen=True)
class ResampleStats:
    """What split the log, for the summary's warnings.

    Attributes
    ----------
    dropouts : int
        Sample steps longer than ``max_gap_samples`` periods.
    dropout_s : float
        Time in them, s.
    strokes_in_dropouts : int
        Strokes touching a dropout.
    strokes_stopped : int
        Strokes touching a sample below ``stop_rpm``.
    strokes_nonfinite : int
        Strokes touching a non-finite speed, air or torque sample.
    samples_nonfinite : int
        Samples with a non-finite speed, air or torque.
    """

    dropouts: int
    dropout_s: float
    strokes_in_dropouts: int
    strokes_stopped: int
    strokes_nonfinite: int
    samples_nonfinite: int


def resample(table: TimeSeriesTable, mapping: ImportMapping) -> tuple[StrokeLog, ResampleStats]:
    """Resample a recording onto crank events.

    Parameters
    ----------
    table : TimeSeriesTable
        The recording (channels named as in ``mapping``).
    mapping : ImportMapping
        Channels, units, sampling per quantity, engine and resampling settings.

    Returns
    -------
    StrokeLog
        One entry per stroke.
    ResampleStats
        Dropouts, stopped and non-finite strokes.

    Raises
    ------
    RecordingError
        A channel the mapping names is missing, or fewer than two finite speed samples.
    """
    t = table.time
    eng = mapping.engine
    rpm = table.channel(mapping.speed.source, "mapping.speed.source") * RPM_PER[mapping.speed.unit]
    air = table.channel(mapping.air.source, "mapping.air.source")
    torque = table.channel(mapping.torque.source, "mapping.torque.source")
    optional = {
        name: table.channel(q.source, f"mapping.{name}.source")
        for name, q in mapping.optional().items()
    }
    extra = {c: table.channel(c) for c in mapping.extra.channels if table.find(c) is not None}

    fin_rpm = np.isfinite(rpm)
    if np.count_nonzero(fin_rpm) < 2:
        raise RecordingError(
            f"speed channel {mapping.speed.source!r} has fewer than two finite samples"
        )
    tf, rf = t[fin_rpm], rpm[fin_rpm]
    te = event_times(tf, rf, eng.event_angle_deg)
    a, b = te[:-1], te[1:]
    n = int(b.size)

    steps = np.diff(t)
    period = float(np.median(steps))
    gap = steps > mapping.resample.max_gap_samples * period * (1.0 + 1e-9)
    fin_core = fin_rpm & np.isfinite(air) & np.isfinite(torque)
    running = np.where(fin_rpm, rpm, -np.inf) >= mapping.resample.stop_rpm
    nonfinite = ~(fin_core[:-1] & fin_core[1:])
    stopped = ~(running[:-1] & running[1:])
    ja, jb = _span(t, a, b)
    in_gap = _count_in_span(gap, ja, jb) > 0
    in_nonfinite = _count_in_span(nonfinite, ja, jb) > 0
    in_stopped = _count_in_span(stopped & ~nonfinite, ja, jb) > 0
    valid = ~(in_gap | in_nonfinite | in_stopped)

    rpm_k = _sample(t, rpm, a, b, mapping.speed.sample)
    q_air = mapping.air
    if q_air.unit in MG_PER_S:
        if q_air.sample == "mean":
            air_k = segment_integral(t, air, a, b) * MG_PER_S[q_air.unit]
        else:
            sps = eng.strokes_per_s(np.interp(b, tf, rf))
            with np.errstate(divide="ignore", invalid="ignore"):
                air_k = value_at(t, air, b) * MG_PER_S[q_air.unit] / sps
    else:
        air_k = _sample(t, air, a, b, q_air.sample)
        if q_air.unit == "%":
            assert q_air.full_charge_mg is not None
            air_k = air_k * (q_air.full_charge_mg / 100.0)
    q_tq = mapping.torque
    torque_k = _sample(t, torque, a, b, q_tq.sample)
    if q_tq.unit == "%":
        assert q_tq.reference_nm is not None
        torque_k = torque_k * (q_tq.reference_nm / 100.0)
    opt_k: dict[str, FloatArray] = {}
    for name, q in mapping.optional().items():
        v = _sample(t, optional[name], a, b, q.sample)
        opt_k[name] = np.round(v) if name == "gear" else v
    extra_k = {c: _sample(t, y, a, b, mapping.extra.sample) for c, y in extra.items()}

    invalid = ~valid
    for col in (rpm_k, air_k, torque_k, *opt_k.values(), *extra_k.values()):
        col[invalid] = np.nan
    segment = segments_of(valid)

    units = {"t_s": "s", "rpm": "rpm", "air_mg": "mg/stroke", "torque_nm": "N·m"}
    for name, q in mapping.optional().items():
        units[name] = q.unit or table.unit(q.source)
    for c in extra_k:
        units[c] = table.unit(c)
    log = StrokeLog(
        k=np.arange(n, dtype=np.int64),
        t_s=np.ascontiguousarray(b),
        segment=segment,
        valid=valid,
        rpm=rpm_k,
        air_mg=air_k,
        torque_nm=torque_k,
        cylinders=eng.cylinders,
        source_format=table.source_format,
        strokes_per_cycle=eng.strokes_per_cycle,
        throttle=opt_k.get("throttle"),
        pedal=opt_k.get("pedal"),
        gear=opt_k.get("gear"),
        spark=opt_k.get("spark"),
        extra=extra_k,
        units=units,
    )
    stats = ResampleStats(
        dropouts=int(np.count_nonzero(gap)),
        dropout_s=float(steps[gap].sum()),
        strokes_in_dropouts=int(np.count_nonzero(in_gap)),
        strokes_stopped=int(np.count_nonzero(in_stopped & ~in_gap)),
        strokes_nonfinite=int(np.count_nonzero(in_nonfinite & ~in_gap)),
        samples_nonfinite=int(np.count_nonzero(~fin_core)),
    )
    return log, stats
