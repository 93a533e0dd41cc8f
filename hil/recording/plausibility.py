"""What a recording's samples may be: the physical ranges of speed, air and torque.

A logger writes what it gets: a MAF cell of 1e20 g/s, a speed of 1e308, a torque scaled by
a reference of 1e300, a signal a foreign DBC decodes far outside its own declared range.
Such a sample is no measurement. :class:`RangeCheck` takes the mapping's ranges
(``mapping.speed.range_rpm``, ``mapping.air.flow_range_g_per_s`` or ``range_mg``,
``mapping.torque.range_nm``), blanks the samples outside them before anything is
integrated (so that one spike cannot swamp the sums of the strokes after it), and counts
them; the resampler makes the strokes they touch invalid, and every stroke whose air lies
outside ``range_mg``. A CAN signal outside its DBC's ``[minimum, maximum]`` is out of range
as well (:func:`declared_range`).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hil.recording.mapping import MG_PER_S, RPM_PER, ImportMapping, short

__all__ = ["QUANTITIES", "DbcRanges", "RangeCheck", "Rule", "declared_range"]

FloatArray = NDArray[np.float64]

QUANTITIES: tuple[str, ...] = ("rpm", "air", "torque")
"""The channels checked (the resampler's names for speed, air and torque)."""


class Rule(NamedTuple):
    """The range of one quantity: the logged value times ``factor`` (to the range's unit)
    must lie within ``low`` … ``high``."""

    factor: float
    low: float
    high: float
    unit: str
    key: str


class RangeCheck:
    """The plausibility ranges of speed, air and torque samples (the mapping's), applied
    to the samples as logged, and the counts of what lay outside.

    Parameters
    ----------
    mapping : ImportMapping
        Units (and references of a ``%``) and ranges.

    Attributes
    ----------
    samples : dict of str to int
        Samples outside their range, by quantity (``rpm``, ``air``, ``torque``).
    strokes_air : int
        Strokes whose air per stroke lies outside ``mapping.air.range_mg``.
    """

    def __init__(self, mapping: ImportMapping) -> None:
        sp, air, tq = mapping.speed, mapping.air, mapping.torque
        if air.unit in MG_PER_S:
            lo, hi = air.flow_range_g_per_s
            air_rule = Rule(MG_PER_S[air.unit] / 1000.0, lo, hi, "g/s", "air.flow_range_g_per_s")
        else:
            f = (air.full_charge_mg or 0.0) / 100.0 if air.unit == "%" else 1.0
            air_rule = Rule(f, *air.range_mg, "mg", "air.range_mg")
        tq_f = (tq.reference_nm or 0.0) / 100.0 if tq.unit == "%" else 1.0
        self.rules = {
            "rpm": Rule(RPM_PER[sp.unit], *sp.range_rpm, "rpm", "speed.range_rpm"),
            "air": air_rule,
            "torque": Rule(tq_f, *tq.range_nm, "N·m", "torque.range_nm"),
        }
        self.air_mg = air.range_mg
        self.names = {"rpm": short(sp.source), "air": short(air.source), "torque": short(tq.source)}
        self.samples = dict.fromkeys(QUANTITIES, 0)
        self.strokes_air = 0

    def blank(self, cols: dict[str, FloatArray]) -> NDArray[np.bool_]:
        """Set the samples of ``cols`` (speed, air and torque as logged, by their
        :data:`QUANTITIES` names) that lie outside their range to NaN and count them; the
        mask of the samples with any."""
        out_any = np.zeros(cols["rpm"].size, dtype=np.bool_)
        with np.errstate(over="ignore", invalid="ignore"):
            for name, r in self.rules.items():
                v = cols[name]
                x = v * r.factor
                out = np.isfinite(v) & ~((x >= r.low) & (x <= r.high))
                n = int(np.count_nonzero(out))
                if n:
                    self.samples[name] += n
                    cols[name] = np.where(out, np.nan, v)
                    out_any |= out
        return out_any

    def air_outside(self, air_mg: FloatArray) -> NDArray[np.bool_]:
        """The strokes whose (finite) air per stroke lies outside ``range_mg``, counted."""
        lo, hi = self.air_mg
        out = np.isfinite(air_mg) & ~((air_mg >= lo) & (air_mg <= hi))
        self.strokes_air += int(np.count_nonzero(out))
        return np.asarray(out, dtype=np.bool_)

    def detail(self) -> str:
        """What lay outside which range, for the summary ("" when nothing)."""
        parts = []
        for name, n in self.samples.items():
            if n:
                r = self.rules[name]
                parts.append(
                    f"{_count(n, 'sample')} of {self.names[name]} outside {r.low:g}…{r.high:g} "
                    f"{r.unit} (mapping.{r.key})"
                )
        if self.strokes_air:
            lo, hi = self.air_mg
            n = self.strokes_air
            parts.append(
                f"{_count(n, 'stroke')} with air outside {lo:g}…{hi:g} mg (mapping.air.range_mg)"
            )
        return "; ".join(parts)


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + "s" * (n != 1)


def declared_range(sig: Any) -> tuple[float, float] | None:
    """A cantools signal's declared ``[minimum, maximum]``, widened by half its resolution
    (a decoded value is ``raw·scale + offset`` in floating point); None when the DBC
    declares none (``[0|0]``) or an empty one."""
    lo, hi = sig.minimum, sig.maximum
    if lo is None and hi is None:
        return None
    half = abs(float(sig.scale or 0.0)) / 2.0
    low = -math.inf if lo is None else float(lo) - half
    high = math.inf if hi is None else float(hi) + half
    return (low, high) if low <= high else None


class DbcRanges:
    """The declared ranges of the CAN signals a log is decoded for: a value outside its
    signal's range is taken as missing (NaN) and counted.

    Parameters
    ----------
    signals : dict of str to cantools signal
        By ``Message.Signal`` name.
    """

    def __init__(self, signals: dict[str, Any]) -> None:
        self.declared = {n: (s.minimum, s.maximum) for n, s in signals.items()}
        self.ranges = {n: declared_range(s) for n, s in signals.items()}
        self.outside = dict.fromkeys(signals, 0)

    def __call__(self, name: str, v: float) -> float:
        """``v``, or NaN (counted) when outside the range of signal ``name``."""
        r = self.ranges[name]
        if r is None or r[0] <= v <= r[1]:
            return v
        self.outside[name] += 1
        return math.nan

    def warnings(self) -> list[str]:
        """One line per signal with values outside its range."""
        return [
            f"{_count(k, 'value')} of {short(n)} outside its DBC range "
            f"[{self.declared[n][0]}, {self.declared[n][1]}]: taken as missing, their strokes "
            "invalid"
            for n, k in self.outside.items()
            if k
        ]
