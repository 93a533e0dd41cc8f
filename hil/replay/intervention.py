"""``hil replay --intervention``: the observer's estimate against an intervention the log
records but the observer is not told about (e.g. an ECU's spark retard)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ecu.errors import ConfigError
from ecu.report import Report
from hil.config import HilConfig
from hil.stream import ChunkResult, StrokeChunk

if TYPE_CHECKING:
    from hil.replay.observe import ObserverReplay

Array = NDArray[np.float64]


@dataclass
class InterventionReport(Report):
    """The observer's estimate against an intervention the log records but the observer is
    not told about (e.g. an ECU's spark retard: basic minus actual torque).

    Attributes
    ----------
    channel : str
        The log's channel of the basic torque (optimum spark, from the air charge).
    scale_nm : float
        N·m per unit of that channel (e.g. MDNORM/100 for ME7's % torque).
    torque_per_air_nm_per_mg : float
        The nominal model's DC gain, N·m per mg: the intervention in air is
        −(basic − actual) / this.
    correlation : float or None
        Pearson correlation of the disturbance estimate with the intervention in air.
    rms_disturbance_mg, rms_intervention_mg : float or None
        The rms of each over the strokes compared, mg per stroke.
    strokes_used : int
        Valid strokes with both values (strokes where the basic torque is at its limit are
        left out: there the intervention is not known).
    """

    channel: str
    scale_nm: float
    torque_per_air_nm_per_mg: float
    correlation: float | None
    rms_disturbance_mg: float | None
    rms_intervention_mg: float | None
    strokes_used: int


class InterventionSink:
    """Gathers what the comparison needs of each chunk (d̂, the basic torque, the torque:
    24 bytes a stroke); :meth:`result` compares. A sink of :func:`hil.stream.replay_range`.

    Raises
    ------
    ConfigError
        A scale that is not a positive number; on the first chunk, a channel the log does
        not have.
    """

    def __init__(self, cfg: HilConfig, channel: str, scale_nm: float) -> None:
        if not (math.isfinite(scale_nm) and scale_nm > 0):
            raise ConfigError(f"--intervention-scale must be a positive number, got {scale_nm}")
        self.gain = float(cfg.nominal.dem().tf().dc_gain())
        self.channel = channel
        self.scale_nm = scale_nm
        self._parts: list[tuple[Array, Array, Array]] = []

    def check(self, extra: dict[str, Array]) -> None:
        """Refuse a log without the channel."""
        if self.channel not in extra:
            have = ", ".join(extra) or "none"
            raise ConfigError(
                f"--intervention {self.channel!r}: the log has no such channel ({have})"
            )

    def __call__(self, chunk: StrokeChunk, res: ChunkResult) -> None:
        self.check(chunk.extra)
        self.add(res.disturbance, chunk.extra[self.channel], chunk.torque)

    def add(self, disturbance_mg: Array, basic: Array, torque_nm: Array) -> None:
        """Take d̂, the channel (unscaled) and the torque of consecutive strokes."""
        self._parts.append(
            (
                np.array(disturbance_mg, dtype=np.float64),
                np.array(basic, dtype=np.float64),
                np.array(torque_nm, dtype=np.float64),
            )
        )

    def result(self) -> tuple[InterventionReport, Array]:
        """The report and the intervention series (mg, NaN where unknown)."""
        d_all, basic_raw, torque = (
            np.concatenate([p[i] for p in self._parts]) if self._parts else np.zeros(0)
            for i in range(3)
        )
        basic = basic_raw * self.scale_nm
        interv = -(basic - torque) / self.gain
        top = np.nanmax(basic) if np.isfinite(basic).any() else math.inf
        ok = np.isfinite(interv) & np.isfinite(d_all) & (basic < 0.99 * top)
        d, v = d_all[ok], interv[ok]
        corr = (
            float(np.corrcoef(d, v)[0, 1]) if d.size > 2 and d.std() > 0 and v.std() > 0 else None
        )
        report = InterventionReport(
            channel=self.channel,
            scale_nm=self.scale_nm,
            torque_per_air_nm_per_mg=self.gain,
            correlation=corr,
            rms_disturbance_mg=float(np.sqrt(np.mean(d**2))) if d.size else None,
            rms_intervention_mg=float(np.sqrt(np.mean(v**2))) if v.size else None,
            strokes_used=int(d.size),
        )
        return report, np.where(ok, interv, math.nan)


def intervention(
    cfg: HilConfig, observed: ObserverReplay, channel: str, scale_nm: float
) -> tuple[InterventionReport, Array]:
    """Compare the disturbance estimate with the torque intervention ``basic − actual``
    converted to air through the nominal model's gain; return the report and the
    intervention series (mg, NaN where unknown)."""
    sink = InterventionSink(cfg, channel, scale_nm)
    s = observed.series
    sink.check(s.extra)
    sink.add(observed.disturbance, s.extra[channel], s.torque)
    return sink.result()
