"""``import_recording``: a time-based recording → a stroke log and its summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.recording.mapping import ImportMapping, normalise_unit
from hil.recording.readers import (
    RecordingError,
    TimeSeriesTable,
    detect_format,
    read_recording,
)
from hil.recording.resample import ResampleStats, resample
from hil.recording.strokelog import ImportSummary, StrokeLog, StrokeRate

__all__ = ["check_units", "import_recording", "summarise"]

_SPEED = ("rpm", "rad/s", "1/s")
_AIR_FLOW = ("g/s", "kg/h")


def _check_one(
    table: TimeSeriesTable, key: str, source: str, unit: str, family: tuple[str, ...]
) -> None:
    stated = table.unit(source)
    canon = normalise_unit(stated) if stated else None
    if canon is None or canon == unit:
        return
    if canon in family:
        raise RecordingError(
            f"mapping.{key}.unit is {unit!r} but the log gives {source!r} in {stated!r} "
            f"(set mapping.{key}.unit={canon})"
        )
    raise RecordingError(
        f"{source!r} (mapping.{key}.source) is in {stated!r} in the log, "
        f"which does not convert to {unit!r} (mapping.{key}.unit)"
    )


def check_units(table: TimeSeriesTable, mapping: ImportMapping) -> None:
    """Refuse a channel whose stated unit contradicts the mapping's.

    A unit the log states and this module recognises must be the mapping's unit (a
    convertible one, e.g. kg/h for g/s, is named in the message); a unit it does not
    recognise (ME7Logger's ``DK``, ``-``, empty) is taken to be the mapping's.

    Raises
    ------
    RecordingError
        One line naming the mapping key and both units.
    """
    _check_one(table, "speed", mapping.speed.source, mapping.speed.unit, _SPEED)
    air_family = _AIR_FLOW if mapping.air.unit in _AIR_FLOW else (mapping.air.unit,)
    _check_one(table, "air", mapping.air.source, mapping.air.unit, air_family)
    _check_one(table, "torque", mapping.torque.source, mapping.torque.unit, (mapping.torque.unit,))


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def summarise(
    log: StrokeLog,
    table: TimeSeriesTable,
    mapping: ImportMapping,
    stats: ResampleStats,
    warnings: list[str],
) -> ImportSummary:
    """The summary of an import (DESIGN §5 keys), with the warnings a user must read."""
    eng = mapping.engine
    valid = log.valid
    rpm = log.rpm[valid]
    sps = np.asarray(eng.strokes_per_s(rpm), dtype=np.float64)
    rate = (
        StrokeRate(float(np.median(sps)), float(sps.min()), float(sps.max()))
        if sps.size
        else StrokeRate(np.nan, np.nan, np.nan)
    )
    fs = 1.0 / table.sample_period_s
    notes = list(warnings)
    if sps.size and fs < rate.max:
        notes.append(
            f"sampled at {_fmt(fs)} Hz, below the stroke rate of {rate.min:.0f}–{rate.max:.0f} "
            f"strokes/s: dynamics above {_fmt(fs / 2)} Hz are not in the data"
        )
    if stats.dropouts:
        notes.append(
            f"{stats.dropouts} logger dropouts (steps over {mapping.resample.max_gap_samples:g} "
            f"sample periods, {stats.dropout_s:.3g} s in all): {stats.strokes_in_dropouts} "
            "strokes in them are invalid"
        )
    if stats.strokes_stopped:
        notes.append(
            f"{stats.strokes_stopped} strokes with the engine below "
            f"{mapping.resample.stop_rpm:g} rpm (mapping.resample.stop_rpm) are invalid"
        )
    if stats.strokes_nonfinite:
        notes.append(
            f"{stats.samples_nonfinite} samples without a finite speed, air or torque: "
            f"{stats.strokes_nonfinite} strokes are invalid"
        )
    if table.source_format == "me7logger" and mapping.torque.source.startswith("mi"):
        notes.append(
            f"torque {mapping.torque.source!r} is the ECU's torque model, "
            "not a cylinder-pressure measurement"
        )
    if table.source_format == "can" and len(table) > 8 * max(len(log), 1):
        notes.append(
            f"{len(table)} frames of {mapping.speed.source} but only {len(log)} strokes by "
            "their time stamps: the time stamps are not engine time (a lockstep bench run?); "
            "hil replay reads such logs stroke by stroke"
        )
    if not valid.any():
        notes.append("no valid strokes")
    units = {"k": "", "t_s": "s", "segment": "", "valid": "", **log.units}
    return ImportSummary(
        source_format=table.source_format,
        strokes=len(log),
        segments=log.segments,
        strokes_invalid=log.strokes_invalid,
        duration_s=float(table.time[-1] - table.time[0]),
        sample_rate_hz=float(fs),
        stroke_rate_hz=rate,
        rpm_min=float(rpm.min()) if rpm.size else float("nan"),
        rpm_max=float(rpm.max()) if rpm.size else float("nan"),
        cylinders=eng.cylinders,
        warnings=notes,
        units={k: units[k] for k in log.columns() if k in units},
    )


def import_recording(
    path: str | Path,
    mapping: ImportMapping,
    dbc: str | Path | None = None,
) -> tuple[StrokeLog, ImportSummary]:
    """Read a time-based recording and resample it onto crank events.

    Parameters
    ----------
    path : path
        ME7Logger CSV, any CSV, ASAM MDF (``.mf4``/``.mdf``) or a python-can CAN log.
    mapping : ImportMapping
        :func:`hil.recording.load_mapping` (a file or a preset, with overrides).
    dbc : path, optional
        DBC of a CAN log (overrides ``mapping.can.dbc``).

    Returns
    -------
    StrokeLog
        One entry per stroke.
    ImportSummary
        Figures and warnings (``to_json()`` is the ``--json`` document).

    Raises
    ------
    RecordingError
        One line: unreadable or mislabelled file, missing channel (listing the log's),
        unit that does not convert, DBC that does not parse.
    """
    fmt = detect_format(path, mapping.format)
    table = read_recording(path, mapping, dbc, fmt=fmt)
    for key, source in mapping.sources().items():
        table.channel(source, f"mapping.{key}")
    check_units(table, mapping)
    warnings = list(table.warnings)
    for c in mapping.extra.channels:
        if table.find(c) is None:
            warnings.append(f"extra channel {c!r} is not in the log: left out")
    log, stats = resample(table, mapping)
    if not log.valid.any():
        speed = table.channel(mapping.speed.source, "mapping.speed.source")
        top = float(np.nanmax(speed)) if np.isfinite(speed).any() else float("nan")
        if not top >= mapping.resample.stop_rpm:
            raise RecordingError(
                f"{str(path)!r}: the speed {mapping.speed.source!r} never rises above "
                f"mapping.resample.stop_rpm = {mapping.resample.stop_rpm:g} (its maximum is "
                f"{top:.0f}): the engine never ran, or the speed unit is wrong"
            )
    return log, summarise(log, table, mapping, stats, warnings)
