"""``hil replay``: recorded engine logs through the observer, back onto a bus, against
golden ECU outputs, and handed over to a plant model.

A log is any file python-can reads (.blf, .asc, .log, .csv, .trc; .mf4 with python-can's
``mf4`` extra). Frames are decoded and supervised exactly as the ECU does; rejected frames
are counted, never fatal.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
from numpy.typing import NDArray

from ecu.bus.codec import FrameCodec
from hil.config import HilConfig
from ecu.control import DisturbanceObserver
from ecu.errors import ConfigError, EcuDobError
from ecu.lti import LinearFilter
from ecu.model import stroke_period_s
from ecu.node import EcuApplication
from ecu.supervision import FrameSupervisor, StrokeAssembler, unwrap
from hil.nodes import PlantApplication
from hil.simulate import make_plant

Array = NDArray[np.float64]
INPUTS = ("EngineTorque", "EngineAir", "TorqueRequest")
LOG_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4")


class ReplayError(EcuDobError):
    """A log that cannot be replayed (unreadable, empty, no engine frames)."""


class GoldenMismatchError(EcuDobError):
    """The ECU's outputs differ from the stored golden outputs."""


def read_log(path: str | Path) -> list[can.Message]:
    """All frames of a log, in file order. Raises ReplayError with one line."""
    p = Path(path)
    if not p.is_file():
        raise ReplayError(f"log {str(p)!r} does not exist")
    if p.suffix.lower() not in LOG_SUFFIXES:
        raise ReplayError(
            f"log {str(p)!r}: unsupported format {p.suffix!r} (use {', '.join(LOG_SUFFIXES)})"
        )
    try:
        with can.LogReader(str(p)) as reader:
            msgs = [m for m in reader if not m.is_error_frame]
    except ImportError as exc:  # e.g. .mf4 without asammdf
        raise ReplayError(f"log {str(p)!r}: {exc}") from None
    except Exception as exc:  # a damaged file: the readers raise many kinds
        raise ReplayError(f"log {str(p)!r} is not a readable {p.suffix} file: {exc}") from None
    if not msgs:
        raise ReplayError(f"log {str(p)!r} holds no frames")
    return msgs


@dataclass
class StrokeSeries:
    """The engine's per-stroke measurements in a log (NaN where a frame was missing)."""

    k: NDArray[np.int_]
    torque: Array
    air: Array
    rpm: Array
    frames_rejected: int
    supervision: dict[str, dict[str, int]]
    assembly: dict[str, int]


def strokes_from_log(msgs: Iterable[can.Message], cfg: HilConfig) -> StrokeSeries:
    """Decode, supervise and pair the plant's frames of a log, one record per stroke."""
    codec = FrameCodec()
    e = cfg.ecu
    sup = FrameSupervisor(
        {"EngineTorque": e.torque_timeout_strokes, "EngineAir": e.air_timeout_strokes},
        max_delta=e.max_counter_delta,
    )
    asm = StrokeAssembler(reorder_window=e.reorder_window)
    records = []
    rejected = 0
    for msg in msgs:
        frame = codec.decode(msg)
        if frame.name not in ("EngineTorque", "EngineAir"):
            continue
        if not sup.check(frame, asm.next_stroke).accepted:
            rejected += 1
            continue
        s = frame.signals
        raw = int(s["StrokeIndex"])
        if frame.name == "EngineTorque":
            records += asm.add_torque(raw, float(s["IndicatedTorque"]), int(s["Cylinder"]), 0)
        else:
            records += asm.add_air(raw, float(s["ThrottleAirMass"]), float(s["EngineSpeed"]), 0)
    while rest := asm.flush():
        records += rest
    if not records:
        raise ReplayError("the log holds no EngineTorque/EngineAir frames")
    nan = math.nan
    return StrokeSeries(
        k=np.array([r.k for r in records]),
        torque=np.array([nan if r.torque is None else r.torque for r in records]),
        air=np.array([nan if r.air is None else r.air for r in records]),
        rpm=np.array([nan if r.rpm is None else r.rpm for r in records]),
        frames_rejected=rejected,
        supervision=sup.stats(),
        assembly=asm.stats.as_dict(),
    )


# -- open loop through the observer (Fig. 11) ------------------------------------------------


@dataclass
class ObserverReplay:
    """Equivalent input and disturbance of a log."""

    series: StrokeSeries
    equivalent_input: Array
    applied_delayed: Array
    disturbance: Array
    metrics: dict[str, Any] = field(default_factory=dict)

    @property
    def equivalent_input_filtered(self) -> Array:
        """Q·(G̃_nom⁻¹·T) = d̂ + Q·u[k−d]: the equivalent input as the observer sees it."""
        return self.disturbance + self._q_applied

    _q_applied: Array = field(default_factory=lambda: np.zeros(0))


def observe_log(cfg: HilConfig, series: StrokeSeries) -> ObserverReplay:
    """Run the log open loop through the observer: G̃_nom⁻¹·T against the throttle air.

    The observer starts in steady state at the first stroke with both values. A missing
    torque is bridged by the observer's model prediction (estimate frozen); a missing air
    value repeats the previous one.
    """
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
    for i in range(first, n):
        torque = float(y[i]) if math.isfinite(y[i]) else None
        u_delayed[i] = obs.applied.peek()
        est[i] = obs.observe(torque, freeze=torque is None)
        v[i] = obs.equivalent_input
        if math.isfinite(u[i]):
            last_u = float(u[i])
        obs.record(last_u)
    d = est[first:]
    d = d[np.isfinite(d)]
    metrics = {
        "strokes": int(n),
        "frames_rejected": series.frames_rejected,
        "rms_disturbance_mg": float(np.sqrt(np.mean(d**2))) if d.size else None,
        "max_disturbance_mg": float(np.max(np.abs(d))) if d.size else None,
        "rms_equivalent_input_error_mg": float(
            np.sqrt(np.nanmean((v[first:] - u_delayed[first:]) ** 2))
        ),
        "missing_torque_strokes": int(np.count_nonzero(~np.isfinite(y))),
        "missing_air_strokes": int(np.count_nonzero(~np.isfinite(u))),
        "supervision": series.supervision,
        "assembly": series.assembly,
        "series": {
            "k": series.k.tolist(),
            "torque": series.torque.tolist(),
            "air": series.air.tolist(),
            "equivalent_input": v.tolist(),
            "air_delayed": u_delayed.tolist(),
            "disturbance": est.tolist(),
        },
    }
    q_applied = np.full(n, math.nan)
    q = LinearFilter(cfg.observer.q())
    q.reset_steady(float(u[first]))
    q_applied[first:], _ = q.filter(u_delayed[first:])
    return ObserverReplay(series, v, u_delayed, est, metrics, q_applied)


# -- the ECU on a log: regression against goldens ---------------------------------------------


def ecu_on_log(cfg: HilConfig, msgs: Sequence[can.Message]) -> dict[str, list[float]]:
    """The ECU's outputs for the input frames of a log, in log order (openpilot's
    process replay): per command, its target stroke, air, mode, and the estimate."""
    app = EcuApplication(cfg, FrameCodec())
    t0 = msgs[0].timestamp if msgs else 0.0
    out: dict[str, list[float]] = {"target": [], "air_command": [], "mode": [], "disturbance": []}
    codec = app.codec
    for msg in msgs:
        frame_name = codec.decode(msg).name
        if frame_name not in INPUTS:
            continue
        t_ns = int((msg.timestamp - t0) * 1e9)
        for sent, _ in app.on_message(msg, t_ns):
            f = codec.decode(sent)
            if f.name == "ThrottleAirCommand":
                out["target"].append(float(f.signals["TargetStroke"]))
                out["air_command"].append(float(f.signals["AirMassCommand"]))
                out["mode"].append(float(f.signals["Mode"]))
            elif f.name == "EcuStatus":
                out["disturbance"].append(float(f.signals["DisturbanceEstimate"]))
    return out


def compare_golden(
    outputs: dict[str, list[float]], golden: dict[str, Any], tolerance_mg: float
) -> dict[str, Any]:
    """Differences between outputs and a golden record; raises GoldenMismatchError if any."""
    report: dict[str, Any] = {"tolerance_mg": tolerance_mg}
    problems = []
    for key, tol in (
        ("target", 0.0),
        ("mode", 0.0),
        ("air_command", tolerance_mg),
        ("disturbance", tolerance_mg),
    ):
        a = np.asarray(outputs.get(key, []), dtype=float)
        b = np.asarray(golden.get(key, []), dtype=float)
        if a.shape != b.shape:
            problems.append(f"{key}: {a.size} values, golden has {b.size}")
            continue
        diff = float(np.max(np.abs(a - b))) if a.size else 0.0
        report[f"max_diff_{key}"] = diff
        if diff > tol:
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
    if speed <= 0.0:
        raise ConfigError(f"--speed must be positive, got {speed}")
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
        if timing == "original":
            due = (msg.timestamp - t0_log) / speed
        else:
            raw = frame.signals.get("StrokeIndex", frame.signals.get("TargetStroke"))
            if raw is None or frame.name == "TorqueRequest":
                due = time.perf_counter() - t_start  # requests go out with the last event
            else:
                k = int(raw) if last_k is None else unwrap(int(raw), last_k)
                if last_k is None:
                    k0 = k
                last_k = k
                due = (k - k0) * period
        delay = due - (time.perf_counter() - t_start)
        if delay > 0:
            time.sleep(delay)
        out = can.Message(
            arbitration_id=msg.arbitration_id,
            data=msg.data,
            dlc=msg.dlc,
            is_extended_id=msg.is_extended_id,
        )
        bus.send(out)
        sent += 1
    return sent


# -- closed loop with plant takeover ----------------------------------------------------------


def takeover(cfg: HilConfig, msgs: Sequence[can.Message], at: int, strokes: int) -> dict[str, Any]:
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
        if f.name in ("EngineTorque", "EngineAir") and f.ok:
            if ecu.assembler.unwrap(int(f.signals["StrokeIndex"])) >= at:
                rest = i
                break
        elif f.name != "TorqueRequest":
            continue
        for sent, _ in ecu.on_message(msg, 0):
            if sent.arbitration_id == codec.frame_id("ThrottleAirCommand"):
                last_command = sent
    later_requests = [m for m, f in decoded[rest:] if f.name == "TorqueRequest" and f.ok]

    before = series.k < at
    air = series.air[before]
    air = np.where(np.isfinite(air), air, np.nanmean(air))
    plant = make_plant(cfg)
    plant.reset_steady(float(air[0]))
    for u in air:  # the recorded input drives the model to the engine's state at `at`
        plant.step(float(u))
    plant_codec = FrameCodec()
    for _, f in decoded[:rest]:  # the model's frames go on with the engine's alive counters
        if f.name in ("EngineTorque", "EngineAir") and f.counter is not None:
            plant_codec.continue_counter(f.name, f.counter)
    app = PlantApplication(plant, float(air[-1]), plant_codec, first_stroke=k0)
    if last_command is not None:
        app.on_message(last_command)
    command_id = codec.frame_id("ThrottleAirCommand")
    commands: list[float] = []
    r = 0
    for _ in range(strokes):
        j = app.k
        while r < len(later_requests):  # what the TCU had sent by this crank event
            target = ecu.assembler.unwrap(
                int(codec.decode(later_requests[r]).signals["TargetStroke"])
            )
            if target > j + ecu.horizon + cfg.tcu.lead_strokes:
                break
            ecu.on_message(later_requests[r], 0)
            r += 1
        for frame in app.event():
            for sent, _ in ecu.on_message(frame, 0):
                if sent.arbitration_id == command_id:
                    app.on_message(sent)
                    commands.append(float(codec.decode(sent).signals["AirMassCommand"]))
    model = np.asarray(app.torque)
    log_after = series.torque[(series.k >= at) & (series.k < at + strokes)]
    n = min(len(log_after), len(model))
    log_before = series.torque[before]
    return {
        "takeover_stroke": at,
        "strokes_after": strokes,
        "torque_before_takeover": float(log_before[-1]),
        "torque_at_takeover_model": float(model[0]),
        "torque_step_at_takeover": float(model[0] - log_before[-1]),
        "max_abs_model_minus_log": float(np.nanmax(np.abs(model[:n] - log_after[:n])))
        if n
        else None,
        "deadline_misses": app.deadline_misses,
        "final_mode": ecu.ladder.mode.name,
        "modes": ecu.summary()["modes"],
        "series": {"model_torque": model.tolist(), "air_command": commands},
    }
