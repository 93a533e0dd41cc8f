"""Figures of the hil commands.

Every axis names its quantity and unit; titles say the plant, the scenario and the
configuration; long runs are drawn as their min/max envelope (:func:`ecu.analysis.plots.
envelope`, 10⁵ strokes stay readable); fault windows, modes other than ``OBSERVER_ACTIVE``,
actuator limits and invalid strokes are shaded; a recorded log is drawn against its time in
seconds with the stroke index on a second axis; legends sit beside the axes, off the
curves. ``note`` (e.g. ``partial: 300 of 1000 strokes (SIGINT)``) is added to a title.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ecu.control import Mode
from ecu.extras import require

matplotlib = require("matplotlib", "plots", "a figure (--plot)")  # one line if it is missing
matplotlib.use("Agg")  # headless: figures are written to files
import matplotlib.pyplot as plt  # noqa: E402

from ecu.analysis.plots import describe as describe_nominal  # noqa: E402
from ecu.analysis.plots import (  # noqa: E402
    legend_outside,
    merge_spans,
    plot_series,
    shade,
    spans,
    stroke_axis,
)

if TYPE_CHECKING:  # the results drawn: the modules that make them import this one
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ecu.strokelog import StrokeLog
    from hil.bench import BenchRun
    from hil.config import HilConfig
    from hil.experiments import ThrottleStep
    from hil.replay import ObserverReplay
    from hil.simulation import SimulationResult

MODE_COLORS = {
    Mode.OBSERVER_HELD: "tab:olive",
    Mode.FEEDFORWARD_ONLY: "tab:orange",
    Mode.LIMP: "tab:red",
}
"""The shading of the modes other than OBSERVER_ACTIVE."""

_MODE_LABELS = {
    Mode.OBSERVER_ACTIVE: "active",
    Mode.OBSERVER_HELD: "held",
    Mode.FEEDFORWARD_ONLY: "ff only",
    Mode.LIMP: "limp",
}


def describe(cfg: HilConfig) -> str:
    """The plant and configuration of a title: plant kind, speed, nominal model, Q, delay."""
    p = cfg.plant
    plant = (
        f"DEM plant (K {p.K:g}, X {p.X:g}, F {p.F:g}, η {p.eta:g})"
        if p.kind == "dem"
        else f"MVEM plant ({p.params or 'default parameters'})"
    )
    return f"{plant} at {p.rpm:g} rpm · {describe_nominal(cfg)}"


def _title(head: str, note: str) -> str:
    return f"{head} — {note}" if note else head


def _gap(n: int) -> int:
    """Runs closer than this many strokes are shaded as one band (≈ one pixel column)."""
    return max(1, n // 1000)


def shade_modes(ax: Axes, x: NDArray[np.float64], mode: NDArray[np.float64]) -> None:
    """Bands where the mode is not OBSERVER_ACTIVE, a colour per mode (NaN: no command)."""
    m = np.asarray(mode, dtype=float)
    for value, color in MODE_COLORS.items():
        runs = merge_spans(spans(m == int(value)), _gap(m.size))
        shade(ax, x, runs, color=color, alpha=0.18, label=f"mode {value.name}")


def shade_faults(ax: Axes, x: NDArray[np.float64], windows: list[tuple[str, int, int]]) -> None:
    """Hatched bands over the windowed faults (stroke ``start`` … ``end``)."""
    n = x.size
    for i, (text, start, end) in enumerate(windows):  # the first six named in the legend
        if start >= n:
            continue
        ax.axvspan(
            x[start], x[min(end, n - 1)], facecolor="none", edgecolor="tab:red", hatch="//",
            lw=0.0, alpha=0.6, zorder=-1, label=f"fault {text}" if i < 6 else None,
        )  # fmt: skip


def plot_torque_split(
    ax: Axes,
    k: np.ndarray,
    torque: np.ndarray,
    efficiency: np.ndarray,
    reference: np.ndarray | None = None,
    unit: str = "N·m",
) -> None:
    """The torque structure on one axis: air torque T/η_sp, ignition torque T − T_air (what
    the spark took away) and the total, with η_sp on a second axis."""
    air = torque / efficiency
    if reference is not None:
        plot_series(ax, k, reference, "k--", lw=1.0, label="reference")
    plot_series(ax, k, air, color="tab:green", lw=1.1, label="air torque T/η_sp")
    plot_series(ax, k, torque - air, color="tab:purple", lw=1.1,
                label="ignition torque T − T_air")  # fmt: skip
    plot_series(ax, k, torque, color="tab:blue", lw=0.9, alpha=0.7, label="total T")
    ax.set_ylabel(f"torque T [{unit}]")
    twin = ax.twinx()
    plot_series(twin, k, efficiency, color="tab:red", lw=0.9, ls=":", label="η_sp")
    twin.set_ylabel("spark efficiency η_sp [–]", color="tab:red")
    twin.set_ylim(min(0.5, float(np.nanmin(efficiency)) - 0.05), 1.05)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = twin.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper left", bbox_to_anchor=(1.08, 1.0), fontsize=7)


def _figure(rows: int, split: bool) -> tuple[Figure, list[Axes]]:
    fig, axes = plt.subplots(
        rows,
        1,
        figsize=(11, 10.5 if split else 8.5),
        sharex=True,
        gridspec_kw={"height_ratios": [2, 1.5, 1.2, 1] if split else [2, 1.2, 1]},
    )
    return fig, list(axes)


def plot_simulation(result: SimulationResult, title: str = "", note: str = "") -> Figure:
    """Reference and torque with and without the observer; command; estimate (cf. Fig. 8);
    with the ignition path also the air-only run and the torque split. Shaded: the settling
    strokes (not evaluated), modes other than OBSERVER_ACTIVE, strokes at an actuator
    limit."""
    dob, ff = result.with_observer, result.feedforward_only
    k = np.arange(len(dob.reference), dtype=float)
    m = result.report
    unit = m.units.get("torque", "N·m")
    split = dob.spark_efficiency is not None
    fig, axes = _figure(4 if split else 3, split)
    a1, a2, a3 = axes[0], axes[-2], axes[-1]
    plot_series(a1, k, dob.reference, "k--", lw=1.3, label="reference r")
    plot_series(
        a1, k, ff.torque, color="tab:orange", lw=1.0,
        label=f"feed-forward only (rms error {m.rms_error_feedforward_only:.2f} {unit})",
    )  # fmt: skip
    if result.air_only is not None:
        plot_series(
            a1, k, result.air_only.torque, color="tab:gray", lw=1.0,
            label=f"air path only (rms error {m.rms_error_air_only or 0:.2f} {unit}, "
            f"peak {m.peak_error_air_only or 0:.2f} {unit})",
        )  # fmt: skip
    extra = (
        f", peak {m.peak_error:.2f} {unit}, fuel penalty {m.fuel_penalty_percent or 0:.2f} %"
        if split
        else ""
    )
    plot_series(
        a1, k, dob.torque, color="tab:blue", lw=1.2,
        label=f"with observer{' and ignition path' if split else ''} "
        f"(rms error {m.rms_error:.2f} {unit}{extra})",
    )  # fmt: skip
    if split:
        assert dob.spark_efficiency is not None
        plot_torque_split(axes[1], k, dob.torque, dob.spark_efficiency, unit=unit)
    a1.set_ylabel(f"indicated torque T [{unit}]")
    head = title or (
        f"hil simulate — scenario {m.scenario}, {m.strokes} strokes, "
        f"preview {'on' if m.preview else 'off'}"
    )
    a1.set_title(_title(head, note) + "\n" + describe(result.cfg), fontsize=8)
    plot_series(a2, k, ff.air, color="tab:orange", lw=1.0, label="air, feed-forward only")
    plot_series(a2, k, dob.air, color="tab:blue", lw=1.0, label="air, with observer")
    plot_series(a2, k, dob.feedforward, color="tab:gray", lw=0.8, ls=":",
                label="feed-forward c")  # fmt: skip
    a2.set_ylabel("throttle air m_at [mg/stroke]")
    plot_series(a3, k, dob.disturbance, color="tab:red", lw=1.0, label="estimate d̂")
    a3.set_ylabel("disturbance d̂ [mg/stroke]")
    a3.set_xlabel("stroke k [–]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        shade(ax, k, [(0, min(m.settle_strokes, k.size - 1))], color="0.9",
              label="settling (not evaluated)" if ax is a1 else None)  # fmt: skip
        shade_modes(ax, k, dob.mode.astype(float))
        shade(ax, k, merge_spans(spans(dob.limited), _gap(k.size)), color="tab:purple",
              alpha=0.12, label="actuator limit" if ax is a1 else None)  # fmt: skip
    for ax in (a1, a2, a3):
        legend_outside(ax)
    fig.tight_layout()
    return fig


def _modes_by_stroke(run: BenchRun, n: int) -> NDArray[np.float64]:
    """The ECU's mode at each plant stroke (NaN: no command for it)."""
    out = np.full(n, np.nan)
    if run.mode_by_stroke:
        ks = np.fromiter(run.mode_by_stroke.keys(), dtype=int)
        vs = np.fromiter(run.mode_by_stroke.values(), dtype=float)
        inside = (ks >= 0) & (ks < n)
        out[ks[inside]] = vs[inside]
    elif run.mode is not None and len(run.mode) == n:
        out[:] = run.mode
    return out


def plot_bench(run: BenchRun, note: str = "") -> Figure:
    """Bench run: torque against the request, the offline simulation with the observer and
    with feed-forward only; command, estimate and mode (when the ECU ran in this process).
    Shaded: fault windows (hatched) and modes other than OBSERVER_ACTIVE."""
    m = run.report
    unit = m.units.get("torque", "N·m")
    n = len(run.torque)
    k = np.arange(n, dtype=float)
    split = run.spark_efficiency is not None and len(run.spark_efficiency) == n
    fig, axes = _figure(4 if split else 3, split)
    a1, a2, a3 = axes[0], axes[-2], axes[-1]
    if split:
        assert run.spark_efficiency is not None
        plot_torque_split(axes[1], k, run.torque, run.spark_efficiency, unit=unit)
    plot_series(a1, k, run.reference[:n], "k--", lw=1.3, label="torque request r (TCU)")
    if run.feedforward_torque is not None:
        rms_ff = m.rms_error_feedforward_only
        plot_series(
            a1, k, run.feedforward_torque[:n], color="tab:orange", lw=1.0,
            label="hil simulate, feed-forward only"
            + (f" (rms error {rms_ff:.2f} {unit})" if rms_ff is not None else ""),
        )  # fmt: skip
    if run.simulate_torque is not None:
        plot_series(
            a1, k, run.simulate_torque[:n], color="tab:cyan", lw=2.5, alpha=0.5,
            label="hil simulate, with observer (no bus)",
        )  # fmt: skip
    air_only = (
        f"; air path only {m.rms_error_air_only:.2f} {unit}, fuel penalty "
        f"{m.fuel_penalty_percent or 0:.2f} %"
        if m.rms_error_air_only is not None
        else ""
    )
    plot_series(
        a1, k, run.torque, color="tab:blue", lw=1.0,
        label=f"bench on {m.interface} (rms error {m.rms_error:.2f} {unit}{air_only})",
    )  # fmt: skip
    a1.set_ylabel(f"indicated torque T [{unit}]")
    lat = m.latency
    rate = "n/a" if m.strokes_per_s is None else f"{m.strokes_per_s:.0f}"
    head = (
        f"hil bench — scenario {m.scenario}, {m.pacing}, {m.strokes} strokes: {rate} strokes/s, "
        f"latency p50 {lat.p50_us or 0:.0f} µs / p99 {lat.p99_us or 0:.0f} µs, "
        f"deadline misses {m.deadline_misses}"
    )
    a1.set_title(
        _title(head, note) + ("\n" + describe(run.cfg) if run.cfg is not None else ""),
        fontsize=8,
    )
    modes = _modes_by_stroke(run, n)
    if run.air_command is not None and run.disturbance is not None and run.mode is not None:
        c = len(run.air_command)
        # the command computed at event k is for segment k+1: drawn where it acts
        kc = np.arange(c, dtype=float)
        plot_series(a2, kc + 1, run.air_command, color="tab:blue", lw=1.0,
                    label="air command u")  # fmt: skip
        plot_series(a2, kc, run.disturbance, color="tab:red", lw=1.0, label="estimate d̂")
        # a step per mode change only (10⁵ strokes of one mode are two points)
        keep = np.unique(np.r_[0, np.flatnonzero(modes[1:] != modes[:-1]) + 1, n - 1])
        a3.step(k[keep], modes[keep], where="post", color="tab:green", lw=1.0)
    a3.set_yticks([int(v) for v in Mode], [_MODE_LABELS[v] for v in Mode], fontsize=7)
    a3.set_ylim(-0.5, 3.5)
    a2.set_ylabel("air command u, estimate d̂\n[mg/stroke]")
    a3.set_ylabel("ECU mode [–]")
    a3.set_xlabel("stroke k [–]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        shade_modes(ax, k, modes)
        shade_faults(ax, k, run.fault_windows)
    for ax in (a1, a2):
        legend_outside(ax)
    fig.tight_layout()
    return fig


def _timed(t_s: np.ndarray, k: np.ndarray) -> bool:
    return t_s.size == k.size and bool(np.isfinite(t_s).any()) and float(np.nanmax(t_s)) > 0


def _shade_invalid(ax: Axes, x: np.ndarray, valid: np.ndarray, label: str | None = None) -> None:
    """Grey bands where strokes are invalid (dropouts, engine stopped): segment borders."""
    if valid.size != x.size or valid.all():
        return
    shade(ax, x, merge_spans(spans(~valid), _gap(x.size)), color="0.85", label=label)


def plot_replay(
    result: ObserverReplay, title: str = "", note: str = "", cfg: HilConfig | None = None
) -> Figure:
    """Equivalent input against the actual throttle air, and the disturbance (Fig. 11).

    Against time in seconds when the log has a clock (the stroke index on a second axis on
    top), else against the stroke index; invalid strokes (segment borders) are shaded. With
    ``cfg`` the title names the observer's nominal model and Q.
    """
    s = result.series
    m = result.report
    unit = m.units.get("torque", "N·m")
    timed = _timed(s.t_s, s.k)
    x = s.t_s.astype(float) if timed else s.k.astype(float)
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    plot_series(a1, x, s.torque, color="tab:blue", lw=1.0, label="torque T (log)")
    a1.set_ylabel(f"indicated torque T [{unit}]")
    se = m.spark_efficiency
    if result.spark_efficiency is not None and se is not None:
        plot_series(
            a1, x, s.torque / result.spark_efficiency, color="tab:green", lw=0.8,
            label=f"T / η_sp ({se.channel}): what the observer sees",
        )  # fmt: skip
        twin = a1.twinx()
        plot_series(twin, x, result.spark_efficiency, color="tab:red", lw=0.6, alpha=0.6)
        twin.set_ylabel("spark efficiency η_sp [–]", color="tab:red")
    a1.set_title(
        _title(
            f"hil replay {title} — Fig. 11: equivalent input and disturbance, "
            f"{m.strokes} strokes ({m.segments} segments, {m.strokes_invalid} invalid)",
            note,
        )
        + ("" if cfg is None else "\nobserver: " + describe_nominal(cfg)),
        fontsize=9,
    )
    plot_series(a2, x, result.equivalent_input, color="tab:orange", lw=0.6, alpha=0.35,
                label="equivalent input G̃_nom⁻¹·T")  # fmt: skip
    plot_series(a2, x, result.equivalent_input_filtered, color="tab:orange", lw=1.4,
                label="… through Q (what the observer compares)")  # fmt: skip
    plot_series(a2, x, result.applied_delayed, color="k", lw=1.2, label="throttle air u[k−d]")
    a2.set_ylabel("air per stroke [mg/stroke]")
    plot_series(a3, x, result.disturbance, color="tab:red", lw=1.0,
                label="disturbance d̂ (Q-filtered)")  # fmt: skip
    iv = m.intervention
    if result.intervention_mg is not None and iv is not None:
        corr = "" if iv.correlation is None else f", correlation {iv.correlation:.2f}"
        plot_series(
            a3, x, result.intervention_mg, color="k", lw=0.8, alpha=0.7,
            label=f"intervention −({iv.channel} − torque)/gain{corr}",
        )  # fmt: skip
    a3.set_ylabel("disturbance d̂ [mg/stroke]")
    a3.set_xlabel("time t [s]" if timed else "stroke k [–]")
    for ax in (a1, a2, a3):
        ax.grid(True, alpha=0.3)
        if s.valid.size == x.size:
            _shade_invalid(ax, x, s.valid, "invalid strokes" if ax is a1 else None)
        legend_outside(ax)
    if timed:
        stroke_axis(a1, x, s.k)
    fig.tight_layout()
    return fig


def plot_import(log: StrokeLog, title: str = "") -> Figure:
    """An imported recording on crank events: speed, air and torque per stroke against time
    (the stroke index on top), invalid strokes shaded."""
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    t = log.t_s.astype(float)
    plot_series(a1, t, log.rpm, color="k", lw=0.8)
    a1.set_ylabel("engine speed n [rpm]")
    a1.set_title(
        f"hil import {title}: {len(log)} strokes, {log.segments} segments, "
        f"{log.strokes_invalid} invalid ({log.cylinders} cylinders)",
        fontsize=10,
    )
    plot_series(a2, t, log.air_mg, color="tab:green", lw=0.8)
    a2.set_ylabel("air per stroke m_a [mg/stroke]")
    plot_series(a3, t, log.torque_nm, color="tab:blue", lw=0.8)
    a3.set_ylabel("indicated torque T [N·m]")
    a3.set_xlabel("time t [s]")
    for ax in (a1, a2, a3):
        ax.grid(True, alpha=0.3)
        _shade_invalid(ax, t, log.valid, "invalid strokes" if ax is a1 else None)
    if not log.valid.all():
        legend_outside(a1)
    stroke_axis(a1, t, log.k)
    fig.tight_layout()
    return fig


def plot_throttle_step(result: ThrottleStep) -> Figure:
    """Fig. 9 (throttle air, torque) and Fig. 10 (actual against nominal, and a zoom)."""
    m = result.report
    k = np.arange(len(result.air))
    k0 = result.step_at
    fig, axes = plt.subplots(4, 1, figsize=(10, 10))
    a1, a2, a3, a4 = axes
    a1.plot(k, result.air, color="k", lw=0.9)
    a1.set_ylabel("throttle air m_at [mg/stroke]")
    a1.set_title(
        f"throttle step on the {m.plant} plant at stroke {k0} — Fig. 9: throttle air and torque",
        fontsize=10,
    )
    a2.plot(k, result.torque, color="tab:blue", lw=0.9)
    a2.set_ylabel("torque T_gen [N·m]")
    for ax in (a3, a4):
        ax.plot(k, result.torque, color="tab:blue", lw=0.9, label="actual")
        ax.plot(k, result.nominal_torque, color="tab:red", lw=1.2, label="nominal model")
        ax.set_ylabel("torque T_gen [N·m]")
        ax.legend(fontsize=8, loc="lower right")
    a3.set_title("Fig. 10: actual and nominal torque for the same throttle air", fontsize=10)
    a4.set_xlim(k0 - 20, k0 + 80)
    a4.set_title(f"zoom: strokes {k0 - 20} … {k0 + 80}", fontsize=9)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("stroke k [–]")
    fig.tight_layout()
    return fig
