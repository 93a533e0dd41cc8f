"""The uncertainty box of the actual plant: ranges of K, F, X and η around a nominal model.

A box comes from the configuration (``analysis.box``: the ranges, with the other parameters
of the ``plant`` section) or from an identification (``ecu identify``'s 95 % half-widths,
widened by a factor, around the identified model). The box of a speed-scheduled fit also
spans the film's F over the log's speed range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ecu.config import RangeBox
from ecu.identify.report import IdentificationReport
from ecu.model import DemParameters

__all__ = ["BOX_AXES", "PHYSICAL", "UncertaintyBox"]

BOX_AXES: tuple[str, ...] = ("K", "F", "X", "eta")
"""The plant parameters a box spans, in this order."""

PHYSICAL: dict[str, tuple[float, float]] = {
    "K": (0.0, 1.0),
    "F": (0.0, 0.999),
    "X": (1e-4, 100.0),
    "eta": (1e-4, 1.0),
}
"""Where each parameter can lie at all (a box is clipped to these)."""


def _clip(name: str, lo: float, hi: float) -> tuple[float, float]:
    a, b = PHYSICAL[name]
    lo2 = min(max(lo, a), b)
    hi2 = min(max(hi, a), b)
    return (lo2, hi2)


@dataclass(frozen=True)
class UncertaintyBox:
    """Actual plants ``base.perturbed(K=…, F=…, X=…, eta=…)`` with each parameter in its range.

    Attributes
    ----------
    ranges : dict of str to (float, float)
        ``(low, high)`` of K, F, X and η (:data:`BOX_AXES`).
    base : DemParameters
        The actual plants' other parameters: H_u, d, AFR, cylinders.
    center : dict of str to float
        The point the box is widened about (the identified model, or the ranges' midpoints).
    source : str
        Where the box came from, for the JSON.
    """

    ranges: dict[str, tuple[float, float]]
    base: DemParameters
    center: dict[str, float]
    source: str

    @classmethod
    def from_ranges(
        cls, box: RangeBox, base: DemParameters, source: str = "analysis.box"
    ) -> UncertaintyBox:
        """The box of the configuration (``analysis.box``) around its midpoints."""
        ranges = {name: _clip(name, *getattr(box, name)) for name in BOX_AXES}
        center = {name: 0.5 * (lo + hi) for name, (lo, hi) in ranges.items()}
        return cls(ranges, base, center, source)

    @classmethod
    def from_identification(
        cls,
        report: IdentificationReport,
        widen: float = 1.0,
        source: str = "identified",
        spread: Mapping[str, float] | None = None,
    ) -> UncertaintyBox:
        """The identified model ± (``widen`` × its 95 % half-width + ``spread`` × its value)
        (clipped to :data:`PHYSICAL`); with speed scheduling, F also spans the log's speed
        range.

        Parameters
        ----------
        report : IdentificationReport
            ``ecu identify``'s result.
        widen : float
            Factor on the 95 % half-widths, –.
        source : str
            Where the box came from, for the JSON.
        spread : mapping of str to float, optional
            Operating spread per parameter (``tune.spread``), fraction of the identified
            value, –: what one log cannot show (η with fuel and spark, the film cold).
        """
        if not (math.isfinite(widen) and widen > 0.0):
            raise ValueError(f"widening factor must be positive, got {widen!r}")
        spread = dict(spread or {})
        bad = [n for n, v in spread.items() if n not in BOX_AXES or not 0.0 <= v < math.inf]
        if bad:
            raise ValueError(f"spread must be ≥ 0 for {', '.join(BOX_AXES)}, got {bad}")
        base = report.model()
        ranges: dict[str, tuple[float, float]] = {}
        center: dict[str, float] = {}
        for name in BOX_AXES:
            v = float(report.parameters[name])
            hw = widen * report.half_width(name) + spread.get(name, 0.0) * abs(v)
            lo, hi = (v - hw, v + hw) if math.isfinite(hw) else PHYSICAL[name]
            if name == "F" and report.speed_schedule is not None:
                f_lo, f_hi = report.speed_schedule.F_range
                lo = min(lo, f_lo - (hw if math.isfinite(hw) else 0.0))
                hi = max(hi, f_hi + (hw if math.isfinite(hw) else 0.0))
            ranges[name] = _clip(name, lo, hi)
            center[name] = min(max(v, ranges[name][0]), ranges[name][1])
        label = f"{source} (±{widen:g}× the 95 % half-widths"
        extra = [f"{n} ±{100.0 * v:g} %" for n, v in spread.items() if v > 0.0]
        label += f", spread {', '.join(extra)})" if extra else ")"
        return cls(ranges, base, center, label)

    def widened(self, factor: float) -> UncertaintyBox:
        """The box scaled by ``factor`` about its centre (clipped to :data:`PHYSICAL`)."""
        ranges = {}
        for name, (lo, hi) in self.ranges.items():
            c = self.center[name]
            ranges[name] = _clip(name, c - factor * (c - lo), c + factor * (hi - c))
        return UncertaintyBox(ranges, self.base, self.center, f"{self.source} ×{factor:.4g}")

    def plant(self, **values: float) -> DemParameters:
        """The actual plant at these K, F, X, η (the others from ``base``)."""
        return self.base.perturbed(**values)

    def to_json(self) -> dict[str, Any]:
        """``{"K": [lo, hi], "F": …, "X": …, "eta": …, "source": …}``."""
        out: dict[str, Any] = {name: list(self.ranges[name]) for name in BOX_AXES}
        out["source"] = self.source
        return out
