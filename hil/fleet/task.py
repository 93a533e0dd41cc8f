"""One log of the fleet: import, replay through the observer (and a second configuration),
identify — one :class:`FleetRow`, whatever happens (a bad log is a row with its error).

:func:`process_log` is the task a Dask worker runs; it never raises, and it holds one chunk
of the log at a time (:mod:`hil.stream`), except with ``identify``, which needs the log's
per-stroke air, torque, speed and validity (33 bytes per stroke) for the fit.
"""

from __future__ import annotations

import dataclasses
import math
import time
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecu import identification  # its names load on first use: the fit only with --identify
from ecu.errors import ConfigError, EcuDobError, one_line
from ecu.report import Report
from ecu.strokelog import StrokeLog
from hil import stream as st
from hil.config import HilConfig, load_config
from hil.fleet.logs import LogRef
from hil.recording import detect_format, load_mapping

__all__ = [
    "IDENTIFY_PARAMETERS",
    "FleetRow",
    "FleetSettings",
    "NamedConfig",
    "RangePart",
    "load_settings",
    "merge_log",
    "plan_log",
    "process_log",
    "process_range",
]

IDENTIFY_PARAMETERS: tuple[str, ...] = ("X", "F", "K", "eta")
"""The DEM parameters of an identification, in the table's order."""


@dataclass(frozen=True)
class NamedConfig:
    """A configuration and where it came from (a file name, or ``default``)."""

    name: str
    cfg: HilConfig


@dataclass(frozen=True)
class FleetSettings:
    """What every log of a fleet is put through (sent to the workers once per task).

    Attributes
    ----------
    configs : tuple of NamedConfig
        The configurations, in the order given, then the default: a log is replayed under
        the first whose ``nominal.cylinders`` is its engine's.
    compare : tuple of NamedConfig or None
        Per entry of ``configs`` (same order), the second configuration: that one with the
        ``--compare`` file on top.
    compare_name : str or None
        The ``--compare`` file.
    mapping : ImportMapping or None
        For time-based recordings (``--mapping``; an ME7Logger CSV without it takes the
        ``me7logger`` preset).
    identify : bool
        Fit the DEM to each log (``ecu.identification``).
    chunk_strokes : int
        Strokes per chunk of the streaming replay.
    bootstrap : int
        Bootstrap replicates of each identification (0: Jacobian intervals only).
    split_strokes : int or None
        A stroke log (``.parquet``) of more strokes is cut into ranges of at least this
        many strokes, each a task of its own, merged exactly (:func:`plan_log`); None: one
        task per log. Not with ``identify`` (the fit needs the whole log in one process).
    """

    configs: tuple[NamedConfig, ...]
    compare: tuple[NamedConfig, ...] | None = None
    compare_name: str | None = None
    mapping: Any = None
    identify: bool = False
    chunk_strokes: int = 16_384
    bootstrap: int = 0
    split_strokes: int | None = None

    def config_for(self, cylinders: int | None) -> tuple[NamedConfig, NamedConfig | None]:
        """The configuration (and its comparison) for an engine of ``cylinders``; the first
        one for a log that does not say.

        Raises
        ------
        ConfigError
            No configuration is for that many cylinders.
        """
        for i, nc in enumerate(self.configs):
            if cylinders is None or nc.cfg.nominal.cylinders == cylinders:
                return nc, (self.compare[i] if self.compare is not None else None)
        have = ", ".join(f"{c.name}: {c.cfg.nominal.cylinders}" for c in self.configs)
        raise ConfigError(
            f"a {cylinders}-cylinder engine, and no --config has nominal.cylinders = "
            f"{cylinders} ({have}); give one, e.g. configs/me7-audi-2.7t.toml for the ME7 logs"
        )


def _tree(path: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ConfigError(f"cannot read {path!r}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path!r} is not TOML: {exc}") from None


def load_settings(
    configs: Sequence[str] = (),
    overrides: Iterable[str] = (),
    *,
    compare: str | None = None,
    mapping: str | None = None,
    identify: bool = False,
    chunk_strokes: int = 16_384,
    bootstrap: int = 0,
    split_strokes: int | None = None,
) -> FleetSettings:
    """Load and check everything before any log is read (bad input fails here, one line).

    Parameters
    ----------
    configs : sequence of str
        ``--config`` files; the default configuration is added last.
    overrides : iterable of str
        ``--set`` items, applied to every configuration (and ``mapping.*`` to the mapping).
    compare : str, optional
        ``--compare`` file, applied on top of each configuration.
    mapping : str, optional
        ``--mapping`` file or preset.
    identify : bool
        ``--identify``.
    chunk_strokes : int
        Strokes per chunk.
    bootstrap : int
        Bootstrap replicates per identification.
    split_strokes : int, optional
        ``--split-strokes``: stroke logs above it are replayed in stroke ranges.
    """
    sets = list(overrides)
    named = [NamedConfig(Path(p).name, load_config(p, sets)) for p in configs]
    named.append(NamedConfig("default", load_config(None, sets)))
    compared: tuple[NamedConfig, ...] | None = None
    if compare is not None:
        if not Path(compare).is_file():
            raise ConfigError(f"--compare {compare!r} does not exist")
        out = []
        for p, nc in zip([*configs, None], named, strict=True):
            base = _tree(p) if p is not None else None
            cfg2 = load_config(compare, sets, preset=base)
            out.append(NamedConfig(f"{nc.name}+{Path(compare).name}", cfg2))
        compared = tuple(out)
    imp = None
    if mapping is not None:
        imp = load_mapping(mapping, sets)
    if chunk_strokes < 1:
        raise ConfigError(f"--chunk-strokes must be positive, got {chunk_strokes}")
    if split_strokes is not None and split_strokes < 1:
        raise ConfigError(f"--split-strokes must be positive, got {split_strokes}")
    return FleetSettings(
        configs=tuple(named),
        compare=compared,
        compare_name=None if compare is None else Path(compare).name,
        mapping=imp,
        identify=identify,
        chunk_strokes=chunk_strokes,
        bootstrap=bootstrap,
        split_strokes=split_strokes,
    )


# -- the row ------------------------------------------------------------------------------


@dataclass
class FleetRow(Report):
    """One log of the fleet table (``hil fleet --out``).

    Attributes
    ----------
    file : str
        The log (path or URL, as listed).
    format : str or None
        ``can`` (the project's matrix), ``strokelog``, ``me7logger``, ``csv``, ``mdf``.
    config : str or None
        The configuration it was replayed under (file name, or ``default``).
    cylinders : int or None
        The engine's cylinders, as the log says.
    strokes, segments, strokes_invalid : int or None
        Strokes, runs of valid strokes, strokes without a valid torque and air.
    frames_rejected : int or None
        Frames refused by the supervisor (CAN logs).
    duration_s : float or None
        Span of the crank events, s.
    rpm_min, rpm_max : float or None
        Speed range over the valid strokes, rev/min.
    rms_disturbance_mg, max_disturbance_mg : float or None
        Of the observer's estimate d̂, mg per stroke.
    max_disturbance_t_s : float or None
        When the largest |d̂| occurred, s.
    max_disturbance_k : int or None
        At which stroke.
    rms_equivalent_input_error_mg : float or None
        rms of G̃_nom⁻¹·T − u[k−d], mg: how well the nominal model tracks the engine.
    observer_restarts : int or None
        Restarts after gaps.
    compare : FleetCompare or None
        With ``--compare``.
    identified : FleetIdentified or None
        With ``--identify``.
    wall_s : float
        Time spent on the log, s.
    error : str
        Why the log could not be replayed, one line ("" when it could).
    """

    file: str
    format: str | None = None
    config: str | None = None
    cylinders: int | None = None
    strokes: int | None = None
    segments: int | None = None
    strokes_invalid: int | None = None
    frames_rejected: int | None = None
    duration_s: float | None = None
    rpm_min: float | None = None
    rpm_max: float | None = None
    rms_disturbance_mg: float | None = None
    max_disturbance_mg: float | None = None
    max_disturbance_t_s: float | None = None
    max_disturbance_k: int | None = None
    rms_equivalent_input_error_mg: float | None = None
    observer_restarts: int | None = None
    compare: FleetCompare | None = None
    identified: FleetIdentified | None = None
    wall_s: float = 0.0
    error: str = ""

    @property
    def ok(self) -> bool:
        """The log was replayed."""
        return not self.error


@dataclass
class FleetCompare(Report):
    """The same replay under the second configuration, and the difference (second − first;
    positive: the second configuration sees more disturbance / tracks worse).

    Attributes
    ----------
    config : str
        The second configuration.
    rms_disturbance_mg, max_disturbance_mg, rms_equivalent_input_error_mg : float or None
        Its figures, mg.
    delta_rms_disturbance_mg, delta_max_disturbance_mg, delta_rms_equivalent_input_error_mg
        Second minus first, mg (None when either is missing).
    """

    config: str
    rms_disturbance_mg: float | None = None
    max_disturbance_mg: float | None = None
    rms_equivalent_input_error_mg: float | None = None
    delta_rms_disturbance_mg: float | None = None
    delta_max_disturbance_mg: float | None = None
    delta_rms_equivalent_input_error_mg: float | None = None


COMPARE_FIGURES: tuple[str, ...] = (
    "rms_disturbance_mg",
    "max_disturbance_mg",
    "rms_equivalent_input_error_mg",
)
"""The tracking/disturbance figures compared between the two configurations."""


@dataclass
class FleetIdentified(Report):
    """The DEM fitted to the log (``ecu.identification``).

    Attributes
    ----------
    parameters : dict of str to float
        ``X``, ``F``, ``K``, ``eta``.
    half_width_95 : dict of str to float
        Their 95 % half-widths.
    d : int or None
        Combustion delay chosen, strokes.
    fit_percent, baseline_fit_percent : float or None
        Fit of the simulated torque, and of a static gain, %.
    strokes_used : int or None
        Strokes in the cost.
    error : str
        Why the log could not be identified ("" when it could).
    """

    parameters: dict[str, float] = field(default_factory=dict)
    half_width_95: dict[str, float] = field(default_factory=dict)
    d: int | None = None
    fit_percent: float | None = None
    baseline_fit_percent: float | None = None
    strokes_used: int | None = None
    error: str = ""


# -- the task ------------------------------------------------------------------------------


def _diff(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or not math.isfinite(a - b) else float(a - b)


class _Collect:
    """Keeps a log's air, torque, speed and validity for the identification."""

    def __init__(self) -> None:
        self.parts: dict[str, list[NDArray[Any]]] = {
            "air": [],
            "torque": [],
            "rpm": [],
            "valid": [],
            "segment": [],
            "t_s": [],
        }

    def __call__(self, chunk: Any, res: Any) -> None:
        self.parts["air"].append(chunk.air)
        self.parts["torque"].append(chunk.torque)
        self.parts["rpm"].append(chunk.rpm)
        self.parts["valid"].append(chunk.valid)
        self.parts["segment"].append(chunk.segment)
        self.parts["t_s"].append(chunk.t_s)

    def array(self, name: str) -> NDArray[Any]:
        return np.concatenate(self.parts[name]) if self.parts[name] else np.zeros(0)


def _identified(
    collected: _Collect, name: str, cylinders: int, fmt: str, bootstrap: int
) -> FleetIdentified:
    valid = collected.array("valid").astype(bool)
    rpm = collected.array("rpm").astype(float)
    valid = valid & np.isfinite(rpm)
    data = StrokeLog(
        name=name,
        segment=collected.array("segment").astype(np.int64),
        valid=valid,
        rpm=rpm,
        air_mg=collected.array("air").astype(float),
        torque_nm=collected.array("torque").astype(float),
        cylinders=cylinders,
        source_format=fmt,
        t_s=collected.array("t_s").astype(float),
    )
    try:
        rep = identification.identify(
            [data], options=identification.IdentifyOptions(bootstrap=bootstrap)
        )
    except EcuDobError as exc:
        return FleetIdentified(error=one_line(exc, 400))
    params = {p: float(rep.parameters[p]) for p in IDENTIFY_PARAMETERS if p in rep.parameters}
    hw = {
        p: float(rep.confidence_95[p].half_width)
        for p in IDENTIFY_PARAMETERS
        if p in rep.confidence_95
    }
    return FleetIdentified(
        parameters=params,
        half_width_95=hw,
        d=int(rep.d),
        fit_percent=float(rep.fit_percent),
        baseline_fit_percent=float(rep.baseline_fit_percent),
        strokes_used=int(rep.strokes_used),
    )


def _cylinders_of(path: Path, settings: FleetSettings) -> tuple[str, int | None, Any]:
    """The kind of a log, its engine's cylinders (None: it does not say) and the mapping
    to import it with (None: not a time-based recording)."""
    if path.suffix.lower() == ".parquet":
        return "strokelog", st.StrokeLogSource(path).cylinders, None
    mapping = settings.mapping
    fmt = detect_format(path, None if mapping is None else mapping.format)
    if fmt == "can" and (mapping is None or mapping.can.dbc is None):
        return "can", st.probe_can_cylinders(path), None
    if mapping is None:
        if fmt != "me7logger":
            raise ConfigError(
                f"a {fmt} file: give --mapping FILE.toml naming its channels "
                "(docs/how-to/own-logs.md)"
            )
        mapping = load_mapping("me7logger")
    return fmt, int(mapping.engine.cylinders), mapping


def _fill(
    row: FleetRow, reports: Sequence[Any], cylinders: int | None, second: NamedConfig | None
) -> None:
    """The row's figures from the replay (and the comparison's)."""
    rep = reports[0]
    for f in dataclasses.fields(FleetRow):
        if f.name in ("file", "format", "config", "compare", "identified", "wall_s", "error"):
            continue
        if hasattr(rep, f.name):
            setattr(row, f.name, getattr(rep, f.name))
    row.cylinders = rep.cylinders if rep.cylinders is not None else cylinders
    if second is not None:
        rep2 = reports[1]
        cmp_ = FleetCompare(config=second.name)
        for name in COMPARE_FIGURES:
            a, b = getattr(rep, name), getattr(rep2, name)
            setattr(cmp_, name, b)
            setattr(cmp_, f"delta_{name}", _diff(b, a))
        row.compare = cmp_


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, EcuDobError):
        return one_line(exc, 400)
    if isinstance(exc, MemoryError):
        return "out of memory"
    return f"{type(exc).__name__}: {one_line(exc, 400)}"


# -- large stroke logs in ranges -------------------------------------------------------------


def plan_log(ref: LogRef, settings: FleetSettings) -> list[tuple[int, int]] | None:
    """The stroke ranges a large stroke log is replayed in (None: one task, the whole log).

    A stroke log (``.parquet``) of more than ``settings.split_strokes`` strokes is cut where
    the observer of the whole log restarts (a torque after ``observer.restart_after_strokes``
    strokes without one, of every configuration used: :func:`hil.stream.restart_points`):
    its state there depends on that stroke alone, so the ranges replayed apart and merged
    (:func:`merge_log`) give the row of the whole log exactly. Never raises: a log it
    cannot plan is replayed whole (and its error reported there).
    """
    if settings.split_strokes is None or settings.identify:
        return None
    try:
        with ref.local_path() as path:
            if path.suffix.lower() != ".parquet":
                return None
            source = st.StrokeLogSource(path)
            if source.rows <= settings.split_strokes:
                return None
            base, second = settings.config_for(source.cylinders)
            cfgs = [base.cfg] if second is None else [base.cfg, second.cfg]
            after = max(c.observer.restart_after_strokes for c in cfgs)
            cuts = st.restart_points(path, after, settings.split_strokes)
            bounds = [0, *(c for c in cuts if c <= source.rows - settings.split_strokes)]
            if len(bounds) < 2:
                return None
            return list(zip(bounds, [*bounds[1:], source.rows], strict=True))
    except Exception:  # the whole-log task reports it
        return None


@dataclass
class RangePart:
    """A stroke range of a log through the observers (:func:`process_range`)."""

    start: int
    results: list[Any] | None = None  # hil.stream.RangeResult, one per configuration
    wall_s: float = 0.0
    error: str = ""


def process_range(ref: LogRef, settings: FleetSettings, start: int, stop: int) -> RangePart:
    """Replay strokes ``start`` … ``stop − 1`` of a stroke log; never raises."""
    t0 = time.perf_counter()
    part = RangePart(start=start)
    try:
        with ref.local_path() as path:
            source = st.StrokeLogSource(path, settings.chunk_strokes, start, stop)
            base, second = settings.config_for(source.cylinders)
            cfgs = [base.cfg] if second is None else [base.cfg, second.cfg]
            part.results = [st.replay_range(source, cfgs, start_stroke=start)]
    except Exception as exc:  # a worker's task: the row says why
        part.error = _error_text(exc)
    part.wall_s = time.perf_counter() - t0
    return part


def merge_log(ref: LogRef, settings: FleetSettings, parts: Sequence[RangePart]) -> FleetRow:
    """The row of a log replayed in ranges: the same as :func:`process_log`'s (``wall_s``
    is the ranges' time added up); never raises."""
    row = FleetRow(file=ref.url, format="strokelog")
    try:
        bad = next((p for p in parts if p.error or p.results is None), None)
        if bad is not None:
            row.error = bad.error or "a range of the log gave no result"
            return row
        with ref.local_path() as path:
            source = st.StrokeLogSource(path)
        row.cylinders = source.cylinders
        base, second = settings.config_for(source.cylinders)
        row.config = base.name
        results = [p.results[0] for p in sorted(parts, key=lambda p: p.start) if p.results]
        _fill(row, st.merge_ranges(results, source), source.cylinders, second)
    except Exception as exc:
        row.error = _error_text(exc)
    finally:
        row.wall_s = sum(p.wall_s for p in parts)
    return row


def process_log(ref: LogRef, settings: FleetSettings) -> FleetRow:
    """Replay one log of the fleet; never raises (an error is the row's ``error``)."""
    t0 = time.perf_counter()
    row = FleetRow(file=ref.url)
    try:
        with ref.local_path() as path:
            fmt, cylinders, mapping = _cylinders_of(path, settings)
            row.format, row.cylinders = fmt, cylinders
            base, second = settings.config_for(cylinders)
            row.config = base.name
            cfgs = [base.cfg] if second is None else [base.cfg, second.cfg]
            source: st.StrokeSource
            if fmt == "strokelog":
                source = st.StrokeLogSource(path, settings.chunk_strokes)
            elif fmt == "can":
                source = st.CanLogSource(path, base.cfg, settings.chunk_strokes)
                source.cylinders = cylinders
            else:
                source = st.RecordingSource(path, mapping, None, settings.chunk_strokes)
            collected = _Collect() if settings.identify else None
            if second is not None and fmt == "can" and second.cfg.ecu != base.cfg.ecu:
                # the second configuration reads the frames differently: a second pass
                first = st.replay_source(source, [base.cfg], sinks=[collected])[0]
                again = st.CanLogSource(path, second.cfg, settings.chunk_strokes)
                again.cylinders = cylinders
                reports = [first, st.replay_source(again, [second.cfg])[0]]
            else:
                reports = st.replay_source(source, cfgs, sinks=[collected])
            _fill(row, reports, cylinders, second)
            if collected is not None:
                row.identified = _identified(
                    collected, ref.name, int(row.cylinders or 4), fmt, settings.bootstrap
                )
    except EcuDobError as exc:
        row.error = one_line(exc, 400)
    except MemoryError:
        row.error = "out of memory"
    except Exception as exc:  # a reader's or library's own error: still one row
        row.error = f"{type(exc).__name__}: {one_line(exc, 400)}"
    row.wall_s = time.perf_counter() - t0
    return row
