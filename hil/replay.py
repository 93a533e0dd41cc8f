"""``hil replay``: recorded engine logs through the observer, back onto a bus, against
golden ECU outputs, and handed over to a plant model.

A log is any file python-can reads (.blf, .asc, .log, .csv, .trc; .mf4 with python-can's
``mf4`` extra). Frames are decoded and supervised exactly as the ECU does; rejected frames
are counted, never fatal.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import can
import numpy as np
from numpy.typing import NDArray

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import (
    ECU_INPUTS,
    EcuStatus,
    EngineAir,
    EngineTorque,
    ThrottleAirCommand,
    TorqueRequest,
)
from ecu.bus.message import BusMessage
from ecu.control import DisturbanceObserver
from ecu.errors import ConfigError, EcuDobError
from ecu.lti import LinearFilter
from ecu.model import stroke_period_s
from ecu.node import EcuApplication
from ecu.report import Report, optional
from ecu.segments import segments_of
from ecu.supervision import unwrap
from ecu.supervision.pipeline import ReceivePipeline
from hil.config import HilConfig
from hil.logfiles import ReplayError as ReplayError  # (re-exported: hil.replay's API)
from hil.logfiles import check_log_path as check_log_path
from hil.logfiles import library_notes, notes_said
from hil.nodes import PlantApplication
from hil.recording.strokelog import StrokeLog
from hil.simulate import make_plant

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

Array = NDArray[np.float64]
INPUTS = tuple(f.NAME for f in ECU_INPUTS)


class GoldenMismatchError(EcuDobError):
    """The ECU's outputs differ from the stored golden outputs."""


def read_log(path: str | Path) -> list[can.Message]:
    """All frames of a log, in file order. Raises ReplayError with one line.

    Examples
    --------
    >>> from hil.replay import read_log
    >>> frames = read_log("tests/data/mvem_gearshift.blf")
    >>> len(frames), sorted({hex(m.arbitration_id) for m in frames})
    (3007, ['0x100', '0x101', '0x110', '0x111', '0x120'])
    """
    p = check_log_path(path)
    try:
        with library_notes("can") as said, can.LogReader(str(p)) as reader:
            msgs = [m for m in reader if not m.is_error_frame]
    except ImportError as exc:  # e.g. .mf4 without asammdf
        raise ReplayError(f"log {str(p)!r}: {exc}") from None
    except Exception as exc:  # a damaged file: the readers raise many kinds
        raise ReplayError(f"log {str(p)!r} is not a readable {p.suffix} file: {exc}") from None
    if not msgs:
        raise ReplayError(f"log {str(p)!r} holds no frames{notes_said(said, 'python-can')}")
    bad = next((i for i, m in enumerate(msgs) if not math.isfinite(m.timestamp)), None)
    if bad is not None:
        raise ReplayError(
            f"log {str(p)!r}: frame {bad + 1} has a non-finite timestamp ({msgs[bad].timestamp})"
        )
    return msgs


@dataclass
class StrokeSeries:
    """The engine's per-stroke measurements in a log (NaN where a frame was missing).

    Attributes
    ----------
    k : ndarray of int
        Stroke index.
    torque, air, rpm : ndarray
        N·m, mg per stroke, rev/min.
    frames_rejected : int
        Frames the supervisor refused (CAN logs).
    supervision, assembly : dict
        The receive pipeline's counts (CAN logs; empty for a stroke log).
    t_s : ndarray
        Time of each crank event, s (the log's clock).
    segment : ndarray of int
        Run of valid strokes (−1: invalid).
    valid : ndarray of bool
        Torque and air present and finite.
    extra : dict of str to ndarray
        Channels carried through from an imported log.
    """

    k: NDArray[np.int_]
    torque: Array
    air: Array
    rpm: Array
    frames_rejected: int
    supervision: dict[str, dict[str, int]]
    assembly: dict[str, int]
    t_s: Array = field(default_factory=lambda: np.zeros(0))
    segment: NDArray[np.int_] = field(default_factory=lambda: np.zeros(0, dtype=int))
    valid: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    extra: dict[str, Array] = field(default_factory=dict)

    @property
    def strokes_invalid(self) -> int:
        """Strokes without a valid torque and air."""
        return int(self.valid.size - np.count_nonzero(self.valid))

    @property
    def segments(self) -> int:
        """Runs of consecutive valid strokes."""
        return int(self.segment.max()) + 1 if self.segment.size and self.segment.max() >= 0 else 0


def strokes_from_strokelog(log: StrokeLog) -> StrokeSeries:
    """The stroke log of ``hil import`` as a series (invalid strokes: NaN, as missing frames)."""
    nan = math.nan
    torque = np.where(log.valid, log.torque_nm, nan)
    air = np.where(log.valid, log.air_mg, nan)
    return StrokeSeries(
        k=log.k.astype(int),
        torque=torque,
        air=air,
        rpm=log.rpm.astype(float),
        frames_rejected=0,
        supervision={},
        assembly={},
        t_s=log.t_s.astype(float),
        segment=log.segment.astype(int),
        valid=log.valid.astype(bool),
        extra={**log.optional(), **log.extra},
    )


def read_series(
    path: str | Path,
    cfg: HilConfig,
    *,
    on_frame: Callable[[int], bool] | None = None,
    on_phase: Callable[[str, int], None] | None = None,
) -> StrokeSeries:
    """A CAN log (through the ECU's receive pipeline) or a stroke log (``.parquet``).

    ``on_phase("decoding", frames)`` announces the decoding of a CAN log and ``on_frame``
    follows it (:func:`strokes_from_log`).

    Examples
    --------
    A log with corrupted torque frames and dropped air frames (``tests/data/README.md``):

    >>> from hil.config import load_config
    >>> from hil.replay import read_series
    >>> s = read_series("tests/data/mvem_faults.csv", load_config())
    >>> s.k.size, s.frames_rejected, s.strokes_invalid, s.segments
    (400, 5, 8, 3)
    """
    if Path(path).suffix.lower() == ".parquet":
        from hil.recording import read_strokelog

        log = read_strokelog(path)
        if log.cylinders != cfg.nominal.cylinders:
            raise ConfigError(
                f"{str(path)!r} is a {log.cylinders}-cylinder engine: set "
                f"nominal.cylinders = {log.cylinders} (and a nominal model for it)"
            )
        return strokes_from_strokelog(log)
    msgs = read_log(path)
    if on_phase is not None:
        on_phase("decoding", len(msgs))
    return strokes_from_log(msgs, cfg, on_frame=on_frame)


def strokes_from_log(
    msgs: Iterable[can.Message],
    cfg: HilConfig,
    *,
    on_frame: Callable[[int], bool] | None = None,
) -> StrokeSeries:
    """Decode, supervise and pair the plant's frames of a log, one record per stroke —
    through the ECU's own receive pipeline.

    ``on_frame(i)`` after the i-th frame (progress); a true answer ends the decoding there
    (the series of the frames so far).
    """
    inputs = ReceivePipeline(cfg.ecu, FrameCodec(), requests=False)
    records = []
    for i, msg in enumerate(msgs, 1):
        t = msg.timestamp
        records += inputs.push(msg, round(t * 1e9) if math.isfinite(t) else 0).records
        if on_frame is not None and on_frame(i):
            break
    records += inputs.drain()
    if not records:
        raise ReplayError("the log holds no EngineTorque/EngineAir frames")
    nan = math.nan
    torque = np.array([nan if r.torque is None else r.torque for r in records])
    air = np.array([nan if r.air is None else r.air for r in records])
    valid = np.isfinite(torque) & np.isfinite(air)
    t_s = np.array([nan if r.t_ns is None else r.t_ns / 1e9 for r in records])
    return StrokeSeries(
        k=np.array([r.k for r in records]),
        torque=torque,
        air=air,
        rpm=np.array([nan if r.rpm is None else r.rpm for r in records]),
        frames_rejected=inputs.rejected,
        supervision=inputs.supervisor.stats(),
        assembly=inputs.assembler.stats.as_dict(),
        t_s=t_s - (t_s[np.isfinite(t_s)][0] if np.isfinite(t_s).any() else 0.0),
        segment=segments_of(valid),
        valid=valid,
    )


def head_of(series: StrokeSeries, n: int) -> StrokeSeries:
    """The first ``n`` strokes of ``series`` (the counts of the receive pipeline kept)."""
    if n >= series.k.size:
        return series

    def cut(a: NDArray[Any]) -> NDArray[Any]:
        return a[:n] if a.size == series.k.size else a

    return dataclasses.replace(
        series,
        k=cut(series.k),
        torque=cut(series.torque),
        air=cut(series.air),
        rpm=cut(series.rpm),
        t_s=cut(series.t_s),
        segment=cut(series.segment),
        valid=cut(series.valid),
        extra={name: cut(a) for name, a in series.extra.items()},
    )


# -- open loop through the observer (Fig. 11) ------------------------------------------------


@dataclass
class ReplaySeries(Report):
    """Per-stroke series of an observer replay (mg, N·m; NaN before the first valid stroke)."""

    k: list[int]
    torque: list[float]
    air: list[float]
    equivalent_input: list[float]
    air_delayed: list[float]
    disturbance: list[float]


@dataclass
class ReplayReport(Report):
    """``hil replay LOG --json``: the disturbance the observer sees in a log (mg per stroke)."""

    strokes: int
    frames_rejected: int
    rms_disturbance_mg: float | None
    max_disturbance_mg: float | None
    rms_equivalent_input_error_mg: float
    missing_torque_strokes: int
    missing_air_strokes: int
    supervision: dict[str, dict[str, int]]
    assembly: dict[str, int]
    series: ReplaySeries
    segments: int = 0
    strokes_invalid: int = 0
    observer_restarts: int = 0
    estimates_invalid: int = 0
    """Strokes from the first valid one on whose estimate is not a finite number (left out
    of the figures; an overflow carries on in the observer's state until a restart)."""
    intervention: InterventionReport | None = optional()
    units: dict[str, str] = field(
        default_factory=lambda: {"torque": "N·m", "air": "mg/stroke", "disturbance": "mg/stroke"}
    )
    spark_efficiency: SparkEfficiencyReport | None = optional()


@dataclass
class ObserverReplay:
    """Equivalent input and disturbance of a log."""

    series: StrokeSeries
    equivalent_input: Array
    applied_delayed: Array
    disturbance: Array
    report: ReplayReport
    _q_applied: Array = field(default_factory=lambda: np.zeros(0))
    intervention_mg: Array | None = None
    spark_efficiency: Array | None = None
    """η_sp per stroke the torque was divided by (``--spark-efficiency``), NaN unknown."""
    disturbance_without: Array | None = None
    """The estimate of the same replay without dividing out η_sp, mg."""

    @property
    def metrics(self) -> dict[str, Any]:
        """The report as JSON."""
        return self.report.to_json()

    def to_dataframe(self) -> pd.DataFrame:
        """One row per stroke: the columns of ``hil replay --series``."""
        import pandas as pd

        return pd.DataFrame(series_columns(self))

    def plot(self, title: str = "") -> Figure:
        """The figure of ``hil replay --plot`` (Fig. 11)."""
        from hil.plots import plot_replay

        return plot_replay(self, title)

    @property
    def equivalent_input_filtered(self) -> Array:
        """Q·(G̃_nom⁻¹·T) = d̂ + Q·u[k−d]: the equivalent input as the observer sees it."""
        return self.disturbance + self._q_applied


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


def spark_efficiency_series(series: StrokeSeries, channel: str) -> Array:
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


class _Figures(NamedTuple):
    """The figures of :class:`ReplayReport` that :func:`_figures` computes."""

    rms_disturbance_mg: float
    max_disturbance_mg: float
    rms_equivalent_input_error_mg: float
    estimates_invalid: int


def _figures(series: StrokeSeries, first: int, est: Array, v: Array, u_delayed: Array) -> _Figures:
    """The replay's figures over the strokes from ``first`` on whose estimate is finite
    (``v − u_delayed``: the equivalent input's error).

    Raises
    ------
    ReplayError
        No finite estimate, or figures that overflow: one line naming the largest values.
    """
    ok = np.isfinite(est)
    ok[:first] = False
    d = est[ok]
    with np.errstate(over="ignore", invalid="ignore"):
        e2 = (v[ok] - u_delayed[ok]) ** 2
        rms = float(np.sqrt(np.mean(d**2))) if d.size else math.nan
        rms_e = float(np.sqrt(np.nanmean(e2))) if not np.isnan(e2).all() else math.nan
    if math.isfinite(rms) and math.isfinite(rms_e):
        invalid = est.size - first - d.size
        return _Figures(rms, float(np.max(np.abs(d))), rms_e, invalid)

    def largest(x: Array, unit: str) -> str:
        size = np.where(np.isfinite(x), np.abs(x), -1.0)[first:]
        i = int(np.argmax(size))
        return f"{size[i]:.3g} {unit} at stroke {int(series.k[first + i])}"

    logged = (
        f"the log's air up to {largest(series.air, 'mg')}, torque {largest(series.torque, 'N·m')}"
    )
    if not d.size:
        what = f"no stroke gives a finite disturbance estimate ({logged})"
    elif not math.isfinite(rms):
        what = f"its rms overflows (d̂ up to {largest(est, 'mg')}; {logged})"
    else:
        what = f"the rms of the equivalent input's error overflows ({logged})"
    raise ReplayError(f"the replay gives no valid figures: {what}")


def observe_log(
    cfg: HilConfig,
    series: StrokeSeries,
    *,
    spark_efficiency: str | None = None,
    on_stroke: Callable[[int], bool] | None = None,
) -> ObserverReplay:
    """Run the log open loop through the observer: G̃_nom⁻¹·T against the throttle air.

    The observer starts in steady state at the first stroke with both values. Invalid
    strokes are handled as the ECU handles missing frames: a missing torque is bridged by
    the observer's model prediction (estimate frozen), a missing air value repeats the
    previous one, and when the torque returns after ``observer.restart_after_strokes`` or
    more missing strokes (a logger dropout, the engine stopped) the observer restarts from
    the operating point instead of carrying its state across the gap.

    With ``spark_efficiency`` (a channel or ``NUM/DEN``, :func:`spark_efficiency_series`)
    the torque is divided by each stroke's η_sp first, as the ECU's torque split feeds its
    observer: the estimate is then the air path's alone, not the ECU's own spark
    interventions; the report's ``spark_efficiency`` compares it with the replay without.

    ``on_stroke(i)`` after the i-th stroke (progress); a true answer ends the replay there
    (the result is of the strokes so far).

    Examples
    --------
    A plant equal to the nominal model leaves (almost) nothing to observe; the nonlinear
    plant's gear shift does (mg of air per stroke):

    >>> from hil.config import load_config
    >>> from hil.replay import observe_log, read_series
    >>> cfg = load_config()
    >>> for log in ("dem_nominal_sine.log", "mvem_gearshift.blf"):
    ...     r = observe_log(cfg, read_series(f"tests/data/{log}", cfg)).report
    ...     print(log, r.strokes, round(r.rms_disturbance_mg, 2))
    dem_nominal_sine.log 400 0.02
    mvem_gearshift.blf 600 51.53
    """
    if spark_efficiency is not None:
        return _observe_with_spark(cfg, series, spark_efficiency, on_stroke)
    nominal = cfg.nominal.dem()
    obs = DisturbanceObserver(nominal, cfg.observer.q())
    y, u = series.torque, series.air
    valid = np.flatnonzero(np.isfinite(y) & np.isfinite(u))
    if valid.size == 0:
        raise ReplayError("no stroke of the log has both a torque and an air value")
    first = int(valid[0])
    obs.reset(float(u[first]), float(y[first]))
    n = len(y)
    v = np.full(n, math.nan)
    est = np.full(n, math.nan)
    u_delayed = np.full(n, math.nan)
    last_u = float(u[first])
    restart_after = cfg.observer.restart_after_strokes
    missing = 0
    restarts = 0
    for i in range(first, n):
        torque = float(y[i]) if math.isfinite(y[i]) else None
        if torque is not None and missing >= restart_after:
            obs.reset(float(u[i]) if math.isfinite(u[i]) else last_u, torque)
            restarts += 1
        missing = 0 if torque is not None else missing + 1
        u_delayed[i] = obs.applied.peek()
        est[i] = obs.observe(torque, freeze=torque is None)
        v[i] = obs.equivalent_input
        if math.isfinite(u[i]):
            last_u = float(u[i])
        obs.record(last_u)
        if on_stroke is not None and on_stroke(i + 1) and i + 1 < n:
            n = i + 1
            series = head_of(series, n)
            y, u, v, est, u_delayed = series.torque, series.air, v[:n], est[:n], u_delayed[:n]
            break
    figures = _figures(series, first, est, v, u_delayed)
    report = ReplayReport(
        strokes=int(n),
        frames_rejected=series.frames_rejected,
        rms_disturbance_mg=figures.rms_disturbance_mg,
        max_disturbance_mg=figures.max_disturbance_mg,
        rms_equivalent_input_error_mg=figures.rms_equivalent_input_error_mg,
        missing_torque_strokes=int(np.count_nonzero(~np.isfinite(y))),
        missing_air_strokes=int(np.count_nonzero(~np.isfinite(u))),
        supervision=series.supervision,
        assembly=series.assembly,
        series=ReplaySeries(
            k=series.k.tolist(),
            torque=series.torque.tolist(),
            air=series.air.tolist(),
            equivalent_input=v.tolist(),
            air_delayed=u_delayed.tolist(),
            disturbance=est.tolist(),
        ),
        segments=series.segments,
        strokes_invalid=series.strokes_invalid,
        observer_restarts=restarts,
        estimates_invalid=figures.estimates_invalid,
    )
    if cfg.nominal.Hu == 1.0:
        report.units["torque"] = "normalised"  # the paper's units (H_u = 1)
    q_applied = np.full(n, math.nan)
    q = LinearFilter(cfg.observer.q())
    q.reset_steady(float(u[first]))
    q_applied[first:], _ = q.filter(u_delayed[first:])
    return ObserverReplay(series, v, u_delayed, est, report, q_applied)


def _observe_with_spark(
    cfg: HilConfig,
    series: StrokeSeries,
    channel: str,
    on_stroke: Callable[[int], bool] | None = None,
) -> ObserverReplay:
    eta = spark_efficiency_series(series, channel)
    with np.errstate(invalid="ignore"):
        air_torque = series.torque / eta  # NaN where η_sp is unknown: a missing torque
    observed = observe_log(cfg, dataclasses.replace(series, torque=air_torque), on_stroke=on_stroke)
    n = observed.report.strokes  # fewer when on_stroke stopped the replay
    series, eta = head_of(series, n), eta[:n]
    without = observe_log(cfg, series)
    m = observed.report
    m.series.torque = series.torque.tolist()  # the log's torque; the observer saw T/η_sp
    known = eta[np.isfinite(eta)]
    w = without.report
    m.spark_efficiency = SparkEfficiencyReport(
        channel=channel,
        strokes_retarded=int(np.count_nonzero(known < 0.999)),
        strokes_above_one=int(np.count_nonzero(known > 1.001)),
        strokes_unknown=int(np.count_nonzero(np.isfinite(series.torque) & ~np.isfinite(eta))),
        mean_efficiency=float(known.mean()) if known.size else None,
        min_efficiency=float(known.min()) if known.size else None,
        rms_disturbance_mg_without=w.rms_disturbance_mg,
        max_disturbance_mg_without=w.max_disturbance_mg,
    )
    observed.series = series
    observed.spark_efficiency = eta
    observed.disturbance_without = without.disturbance
    return observed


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


def intervention(
    cfg: HilConfig, observed: ObserverReplay, channel: str, scale_nm: float
) -> tuple[InterventionReport, Array]:
    """Compare the disturbance estimate with the torque intervention ``basic − actual``
    converted to air through the nominal model's gain; return the report and the
    intervention series (mg, NaN where unknown)."""
    s = observed.series
    if channel not in s.extra:
        have = ", ".join(s.extra) or "none"
        raise ConfigError(f"--intervention {channel!r}: the log has no such channel ({have})")
    if not (math.isfinite(scale_nm) and scale_nm > 0):
        raise ConfigError(f"--intervention-scale must be a positive number, got {scale_nm}")
    gain = float(cfg.nominal.dem().tf().dc_gain())
    basic = s.extra[channel] * scale_nm
    interv = -(basic - s.torque) / gain
    top = np.nanmax(basic) if np.isfinite(basic).any() else math.inf
    ok = np.isfinite(interv) & np.isfinite(observed.disturbance) & (basic < 0.99 * top)
    d, v = observed.disturbance[ok], interv[ok]
    corr = float(np.corrcoef(d, v)[0, 1]) if d.size > 2 and d.std() > 0 and v.std() > 0 else None
    report = InterventionReport(
        channel=channel,
        scale_nm=scale_nm,
        torque_per_air_nm_per_mg=gain,
        correlation=corr,
        rms_disturbance_mg=float(np.sqrt(np.mean(d**2))) if d.size else None,
        rms_intervention_mg=float(np.sqrt(np.mean(v**2))) if v.size else None,
        strokes_used=int(d.size),
    )
    return report, np.where(ok, interv, math.nan)


def series_columns(observed: ObserverReplay) -> dict[str, NDArray[Any]]:
    """One row per stroke: the columns of ``hil replay --series`` (docs/reference/contracts.md)."""
    s = observed.series
    cols: dict[str, NDArray[Any]] = {
        "k": s.k,
        "t_s": s.t_s if s.t_s.size == s.k.size else np.full(s.k.size, math.nan),
        "segment": s.segment if s.segment.size == s.k.size else np.zeros(s.k.size, dtype=int),
        "valid": s.valid if s.valid.size == s.k.size else np.isfinite(s.torque + s.air),
        "rpm": s.rpm,
        "air_mg": s.air,
        "torque_nm": s.torque,
        "equivalent_input_mg": observed.equivalent_input,
        "disturbance_mg": observed.disturbance,
    }
    for name, col in s.extra.items():
        cols.setdefault(name, col)
    return cols


def write_series(path: Path, observed: ObserverReplay) -> None:
    """Write the per-stroke series to ``path`` (Parquet or CSV by suffix; the caller makes it
    atomic)."""
    import pandas as pd

    df = pd.DataFrame(series_columns(observed))
    if path.suffix.lower() == ".parquet":
        df.to_parquet(path, index=False)
    else:
        df.to_csv(path, index=False)


# -- the ECU on a log: regression against goldens ---------------------------------------------


@dataclass
class EcuOutputs(Report):
    """The ECU's outputs on a log, per stroke it commanded (a golden record)."""

    target: list[float] = field(default_factory=list)
    air_command: list[float] = field(default_factory=list)
    mode: list[float] = field(default_factory=list)
    disturbance: list[float] = field(default_factory=list)


GOLDEN_KEYS: tuple[str, ...] = ("target", "air_command", "mode", "disturbance")


def ecu_on_log(cfg: HilConfig, msgs: Sequence[can.Message]) -> EcuOutputs:
    """The ECU's outputs for the input frames of a log (openpilot's process replay), driven
    by the log's own clock: each frame is handed over at its recorded time, and between two
    frames the ECU's timer runs whenever its pairing deadline falls before the next one, so
    a stroke whose partner frame is missing is closed exactly as on the bus."""
    app = EcuApplication(cfg, FrameCodec())
    codec = app.codec
    out = EcuOutputs()
    inputs = [m for m in msgs if codec.decode(m).name in INPUTS]
    if not inputs:
        return out
    t0 = inputs[0].timestamp

    def take(frames: Iterable[can.Message]) -> None:
        for sent in frames:
            v = codec.decode(sent).value
            if isinstance(v, ThrottleAirCommand):
                out.target.append(float(v.target_stroke))
                out.air_command.append(float(v.air_mg))
                out.mode.append(float(v.mode))
            elif isinstance(v, EcuStatus):
                out.disturbance.append(float(v.disturbance_mg))

    for msg in inputs:
        t_ns = round((msg.timestamp - t0) * 1e9)
        while (deadline := app.next_deadline_ns()) is not None and deadline < t_ns:
            take(o.msg for o in app.on_timer(deadline).frames)
        take(o.msg for o in app.on_message(msg, t_ns).frames)
    while (deadline := app.next_deadline_ns()) is not None:
        step = app.on_timer(deadline)
        if not step.frames and app.next_deadline_ns() == deadline:
            break
        take(o.msg for o in step.frames)
    return out


@dataclass
class GoldenReport(Report):
    """``hil replay --golden --json``: the largest differences from the golden record."""

    tolerance_mg: float
    max_diff_target: float = 0.0
    max_diff_mode: float = 0.0
    max_diff_air_command: float = 0.0
    max_diff_disturbance: float = 0.0
    units: dict[str, str] = field(
        default_factory=lambda: {
            "tolerance_mg": "mg/stroke",
            "air_command": "mg/stroke",
            "disturbance": "mg/stroke",
            "target": "strokes",
            "mode": "–",
        }
    )


def load_golden(path: Path) -> dict[str, list[float]]:
    """A golden record: a JSON object whose keys :data:`GOLDEN_KEYS` are lists of numbers."""
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ReplayError(f"golden file {str(path)!r} is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ReplayError(f"golden file {str(path)!r} is not a JSON object")
    out: dict[str, list[float]] = {}
    for key in GOLDEN_KEYS:
        values = data.get(key)
        if not isinstance(values, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in values
        ):
            raise ReplayError(
                f"golden file {str(path)!r}: {key!r} must be a list of numbers "
                "(null and non-numbers are refused)"
            )
        out[key] = [float(x) for x in values]
    return out


def compare_golden(
    outputs: EcuOutputs, golden: dict[str, list[float]], tolerance_mg: float
) -> GoldenReport:
    """Differences between outputs and a golden record; raises GoldenMismatchError if any.

    Fails safe: a non-finite value on either side or a non-finite tolerance is a mismatch,
    never a pass (a NaN difference is not greater than any tolerance).
    """
    if not (math.isfinite(tolerance_mg) and tolerance_mg >= 0.0):
        raise ConfigError(f"--tolerance must be a finite number ≥ 0, got {tolerance_mg}")
    report = GoldenReport(tolerance_mg=tolerance_mg)
    problems = []
    produced = outputs.to_json()
    for key, tol in (
        ("target", 0.0),
        ("mode", 0.0),
        ("air_command", tolerance_mg),
        ("disturbance", tolerance_mg),
    ):
        a = np.asarray(produced.get(key, []), dtype=float)
        b = np.asarray(golden.get(key, []), dtype=float)
        if a.shape != b.shape:
            problems.append(f"{key}: {a.size} values, golden has {b.size}")
            continue
        bad = ~(np.isfinite(a) & np.isfinite(b))
        if bad.any():
            i = int(np.argmax(bad))
            problems.append(f"{key}[{i}] = {a[i]:g}, golden {b[i]:g} (not a finite number)")
            setattr(report, f"max_diff_{key}", math.inf)
            continue
        diff = float(np.max(np.abs(a - b))) if a.size else 0.0
        setattr(report, f"max_diff_{key}", diff)
        if not diff <= tol:
            i = int(np.argmax(np.abs(a - b)))
            problems.append(f"{key}[{i}] = {a[i]:g}, golden {b[i]:g} (|diff| {diff:g} > {tol:g})")
    if problems:
        raise GoldenMismatchError("outputs differ from the golden record: " + "; ".join(problems))
    return report


# -- onto a bus ------------------------------------------------------------------------------


def replay_to_bus(
    bus: can.BusABC,
    msgs: Sequence[can.Message],
    *,
    timing: str = "original",
    rpm: float = 1500.0,
    speed: float = 1.0,
    names: Sequence[str] = INPUTS,
) -> int:
    """Send the log's input frames (plant and TCU) onto ``bus``; return how many.

    ``original`` keeps the recorded gaps between frames; ``stroke`` sends each crank event's
    frames at ``k · T`` with T the stroke period at ``rpm``. ``speed`` divides the time.
    """
    if not (math.isfinite(speed) and speed > 0.0):
        raise ConfigError(f"--speed must be a positive number, got {speed}")
    codec = FrameCodec()
    chosen = [(m, codec.decode(m)) for m in msgs]
    chosen = [(m, f) for m, f in chosen if f.name in names]
    if not chosen:
        raise ReplayError("the log holds no frames to replay")
    period = stroke_period_s(rpm) / speed
    t0_log = chosen[0][0].timestamp
    last_k: int | None = None  # the last crank event sent, for unwrapping
    k0 = 0
    t_start = time.perf_counter()
    sent = 0
    for msg, frame in chosen:
        event = frame.value
        if timing == "original":
            due = (msg.timestamp - t0_log) / speed
        elif isinstance(event, EngineTorque | EngineAir):
            k = event.stroke if last_k is None else unwrap(event.stroke, last_k)
            if last_k is None:
                k0 = k
            last_k = k
            due = (k - k0) * period
        else:
            due = time.perf_counter() - t_start  # requests go out with the last event
        delay = due - (time.perf_counter() - t_start)
        if delay > 0:
            time.sleep(delay)
        out = BusMessage(
            arbitration_id=msg.arbitration_id,
            data=msg.data,
            dlc=msg.dlc,
            is_extended_id=msg.is_extended_id,
        )
        bus.send(out)
        sent += 1
    return sent


# -- closed loop with plant takeover ----------------------------------------------------------


@dataclass
class TakeoverSeries(Report):
    """The model's torque (N·m) and the ECU's commands (mg) after the takeover."""

    model_torque: list[float]
    air_command: list[float]


@dataclass
class TakeoverReport(Report):
    """``hil replay --takeover N --json``."""

    takeover_stroke: int
    strokes_after: int
    torque_before_takeover: float
    torque_at_takeover_model: float
    torque_step_at_takeover: float
    max_abs_model_minus_log: float | None
    deadline_misses: int
    final_mode: str
    modes: dict[str, int]
    series: TakeoverSeries
    units: dict[str, str] = field(
        default_factory=lambda: {"torque": "N·m", "air": "mg/stroke", "counts": "strokes"}
    )


def takeover(cfg: HilConfig, msgs: Sequence[can.Message], at: int, strokes: int) -> TakeoverReport:
    """Replay the log into the ECU up to stroke ``at``, then let the plant model run on.

    The plant's state at ``at`` is estimated by driving the model from a steady start with
    the recorded throttle air of the strokes before ``at``; the ECU keeps the state the
    recorded frames gave it and the last command it sent, so the hand-over is bumpless
    when the model matches the engine. The log's later torque requests go on feeding the
    ECU (the last one is held when they run out).
    """
    series = strokes_from_log(msgs, cfg)
    k0, k_last = int(series.k[0]), int(series.k[-1])
    if not k0 < at <= k_last:
        raise ConfigError(f"--takeover {at} must lie inside the log's strokes {k0 + 1} … {k_last}")
    codec = FrameCodec()
    ecu = EcuApplication(cfg, FrameCodec())
    decoded = [(m, codec.decode(m)) for m in msgs]
    last_command: can.Message | None = None
    rest = 0
    for i, (msg, f) in enumerate(decoded):
        v = f.value
        if isinstance(v, EngineTorque | EngineAir) and f.ok:
            if ecu.assembler.unwrap(v.stroke) >= at:
                rest = i
                break
        elif f.name != TorqueRequest.NAME:
            continue
        for out in ecu.on_message(msg, 0).frames:
            if isinstance(codec.decode(out.msg).value, ThrottleAirCommand):
                last_command = out.msg
    later_requests = [
        f.value for _, f in decoded[rest:] if isinstance(f.value, TorqueRequest) and f.ok
    ]
    later_frames = [m for m, f in decoded[rest:] if isinstance(f.value, TorqueRequest) and f.ok]

    before = series.k < at
    air, log_before = series.air[before], series.torque[before]
    for values, name in ((air, "air"), (log_before, "torque")):
        if not np.isfinite(values).any():
            later = series.k[~before & np.isfinite(series.air) & np.isfinite(series.torque)]
            hint = f"; the first stroke with both is {int(later[0])}" if later.size else ""
            raise ReplayError(
                f"--takeover {at}: no stroke before {at} has a recorded {name} (the plant "
                f"model starts from the engine's air and torque up to the takeover){hint}"
            )
    air = np.where(np.isfinite(air), air, np.mean(air[np.isfinite(air)]))
    plant = make_plant(cfg)
    plant.reset_steady(float(air[0]))
    for u in air:  # the recorded input drives the model to the engine's state at `at`
        plant.step(float(u))
    plant_codec = FrameCodec()
    for _, f in decoded[:rest]:  # the model's frames go on with the engine's alive counters
        if f.name in (EngineTorque.NAME, EngineAir.NAME) and f.counter is not None:
            plant_codec.continue_counter(f.name, f.counter)
    app = PlantApplication(plant, float(air[-1]), plant_codec, first_stroke=k0)
    if last_command is not None:
        app.on_message(last_command)
    commands: list[float] = []
    r = 0
    for _ in range(strokes):
        j = app.k
        while r < len(later_requests):  # what the TCU had sent by this crank event
            target = ecu.assembler.unwrap(later_requests[r].target_stroke)
            if target > j + ecu.horizon + cfg.tcu.lead_strokes:
                break
            ecu.on_message(later_frames[r], 0)
            r += 1
        for frame in app.event():
            for out in ecu.on_message(frame, 0).frames:
                cmd = codec.decode(out.msg).value
                if isinstance(cmd, ThrottleAirCommand):
                    app.on_message(out.msg)
                    commands.append(float(cmd.air_mg))
    model = np.asarray(app.torque)
    log_after = series.torque[(series.k >= at) & (series.k < at + strokes)]
    n = min(len(log_after), len(model))
    torque_before = float(log_before[np.isfinite(log_before)][-1])  # the last recorded
    return TakeoverReport(
        takeover_stroke=at,
        strokes_after=strokes,
        torque_before_takeover=torque_before,
        torque_at_takeover_model=float(model[0]),
        torque_step_at_takeover=float(model[0]) - torque_before,
        max_abs_model_minus_log=float(np.nanmax(np.abs(model[:n] - log_after[:n]))) if n else None,
        deadline_misses=app.deadline_misses,
        final_mode=ecu.ladder.mode.name,
        modes=ecu.report().modes,
        series=TakeoverSeries(model_torque=model.tolist(), air_command=commands),
    )
