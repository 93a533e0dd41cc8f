"""``hil replay --spark-efficiency``: the torque divided by each stroke's spark efficiency
η_sp before the observer, as the ECU's torque split feeds its observer."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecu.errors import ConfigError
from ecu.report import Report
from hil.replay.logs import StrokeSeries
from hil.stream import StreamReport, StrokeChunk
from hil.stream.observer import BlockSum

Array = NDArray[np.float64]

SPARK_EFFICIENCY_FLOOR = 0.05
"""Below this spark efficiency (a fuel cut, an engine stalling) a stroke's torque says too
little about its air: it counts as a missing torque for the observer."""


@dataclass
class SparkEfficiencyReport(Report):
    """The ignition path known (``hil replay --spark-efficiency``): the torque divided by the
    spark efficiency η_sp of each stroke before the observer, as the ECU does.

    Attributes
    ----------
    channel : str
        Where η_sp came from: a channel of the log, or ``NUM/DEN`` of two (ME7:
        ``mifa_w/mibas_w``, actual over basic torque).
    strokes_retarded : int
        Strokes with η_sp below 0.999.
    strokes_above_one : int
        Strokes with η_sp above 1.001: the log's basic torque is below its torque there
        (ME7 on boost at full load), so the channel is not a pure spark efficiency; it is
        divided out all the same, as the log states it.
    strokes_unknown : int
        Strokes with a torque but no usable η_sp (missing, or below
        :data:`SPARK_EFFICIENCY_FLOOR`): missing torques for the observer.
    mean_efficiency, min_efficiency : float or None
        Of the usable η_sp, –.
    rms_disturbance_mg_without, max_disturbance_mg_without : float or None
        The same replay without dividing η_sp out, mg per stroke: the estimate then also
        reports the ECU's own spark interventions.
    """

    channel: str
    strokes_retarded: int
    strokes_above_one: int
    strokes_unknown: int
    mean_efficiency: float | None
    min_efficiency: float | None
    rms_disturbance_mg_without: float | None
    max_disturbance_mg_without: float | None


def spark_efficiency_series(series: StrokeSeries | StrokeChunk, channel: str) -> Array:
    """η_sp per stroke from a log: ``channel`` itself, or ``NUM/DEN`` of two channels (ME7:
    ``mifa_w/mibas_w``, actual over basic torque), as the log states it (not capped at 1);
    NaN where unknown or below :data:`SPARK_EFFICIENCY_FLOOR`.

    Sample the channels as the torque is sampled (the import mapping's ``[extra] sample``
    = the ``[torque] sample``, ``"mean"`` by default), so that the ratio is the torque's own.

    Raises
    ------
    ConfigError
        A malformed ``channel`` or a channel the log does not have.
    """
    names = [n.strip() for n in channel.split("/")]
    if len(names) > 2 or not all(names):
        raise ConfigError(
            f"--spark-efficiency {channel!r}: expected CHANNEL or NUM/DEN (e.g. mifa_w/mibas_w)"
        )
    have = ", ".join(series.extra) or "none"
    for n in names:
        if n not in series.extra:
            raise ConfigError(
                f"--spark-efficiency {channel!r}: the log has no channel {n!r} ({have}; "
                "declare it in the import mapping's [extra] channels)"
            )
    eta = np.asarray(series.extra[names[0]], dtype=float)
    if len(names) == 2:
        den = np.asarray(series.extra[names[1]], dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            eta = np.where(den > 0.0, eta / den, math.nan)
    return np.where(np.isfinite(eta) & (eta >= SPARK_EFFICIENCY_FLOOR), eta, math.nan)


class SparkTally:
    """The torque an observer is given, chunk by chunk (:data:`hil.stream.TorqueOf`):
    T/η_sp, NaN (a missing torque) where η_sp is unknown; and the counts of the report.
    :attr:`eta` holds the last chunk's η_sp."""

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.eta: Array = np.zeros(0)
        self.strokes = 0
        self.retarded = self.above_one = self.unknown = 0
        self.sum = BlockSum()
        self.min = math.inf

    def __call__(self, chunk: StrokeChunk) -> Array:
        eta = spark_efficiency_series(chunk, self.channel)
        at = np.flatnonzero(np.isfinite(eta))
        known = eta[at]
        self.retarded += int(np.count_nonzero(known < 0.999))
        self.above_one += int(np.count_nonzero(known > 1.001))
        self.unknown += int(np.count_nonzero(np.isfinite(chunk.torque) & ~np.isfinite(eta)))
        self.sum.add(known, self.strokes + at)
        if known.size:
            self.min = min(self.min, float(known.min()))
        self.strokes += len(chunk)
        self.eta = eta
        with np.errstate(invalid="ignore"):
            return np.asarray(chunk.torque / eta, dtype=np.float64)

    def report(self, without: StreamReport) -> SparkEfficiencyReport:
        """The report, ``without`` the replay of the log's own torque."""
        n = self.sum.count
        return SparkEfficiencyReport(
            channel=self.channel,
            strokes_retarded=self.retarded,
            strokes_above_one=self.above_one,
            strokes_unknown=self.unknown,
            mean_efficiency=self.sum.total() / n if n else None,
            min_efficiency=self.min if n else None,
            rms_disturbance_mg_without=without.rms_disturbance_mg,
            max_disturbance_mg_without=without.max_disturbance_mg,
        )
