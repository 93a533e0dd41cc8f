"""Figures of the hil commands."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from hil.bench import BenchRun
from hil.experiments import ThrottleStep
from hil.recording.strokelog import StrokeLog
from hil.replay import ObserverReplay
from hil.simulate import SimulationResult


def plot_torque_split(
    ax: Axes,
    k: np.ndarray,
    torque: np.ndarray,
    efficiency: np.ndarray,
    reference: np.ndarray | None = None,
) -> None:
    """The torque structure on one axis: air torque T/η_sp, ignition torque T − T_air (what
    the spark took away) and the total, with η_sp on a second axis."""
    air = torque / efficiency
    if reference is not None:
        ax.plot(k, reference, "k--", lw=1.0, label="reference")
    ax.plot(k, air, color="tab:green", lw=1.1, label="air torque T/η_sp")
    ax.plot(k, torque - air, color="tab:purple", lw=1.1, label="ignition torque T − T_air")
    ax.plot(k, torque, color="tab:blue", lw=0.9, alpha=0.7, label="total T")
    ax.set_ylabel("torque [N·m]")
    ax.legend(fontsize=7, loc="center left")
    twin = ax.twinx()
    twin.plot(k, efficiency, color="tab:red", lw=0.9, ls=":", label="η_sp")
    twin.set_ylabel("spark efficiency η_sp [–]", color="tab:red")
    twin.set_ylim(min(0.5, float(np.nanmin(efficiency)) - 0.05), 1.05)
    twin.legend(fontsize=7, loc="lower right")


def plot_simulation(result: SimulationResult, title: str = "") -> Figure:
    """Reference and torque with and without the observer; command; estimate (cf. Fig. 8);
    with the ignition path also the air-only run and the torque split."""
    dob, ff = result.with_observer, result.feedforward_only
    k = np.arange(len(dob.reference))
    m = result.report
    split = dob.spark_efficiency is not None
    fig, axes = plt.subplots(
        4 if split else 3,
        1,
        figsize=(9, 10.5 if split else 8),
        sharex=True,
        gridspec_kw={"height_ratios": [2, 1.5, 1.2, 1] if split else [2, 1.2, 1]},
    )
    a1, a2, a3 = axes[0], axes[-2], axes[-1]
    a1.plot(k, dob.reference, "k--", lw=1.3, label="reference")
    a1.plot(
        k,
        ff.torque,
        color="tab:orange",
        lw=1.0,
        label=f"feed-forward only (rms err {m.rms_error_feedforward_only:.2f})",
    )
    if result.air_only is not None:
        a1.plot(
            k,
            result.air_only.torque,
            color="tab:gray",
            lw=1.0,
            label=f"air path only (rms err {m.rms_error_air_only or 0:.2f}, "
            f"peak {m.peak_error_air_only or 0:.2f})",
        )
    a1.plot(
        k,
        dob.torque,
        color="tab:blue",
        lw=1.2,
        label=f"with observer{' and ignition path' if split else ''} "
        f"(rms err {m.rms_error:.2f}"
        + (
            f", peak {m.peak_error:.2f}, fuel penalty {m.fuel_penalty_percent or 0:.2f} %"
            if split
            else ""
        )
        + ")",
    )
    if split:
        assert dob.spark_efficiency is not None
        plot_torque_split(axes[1], k, dob.torque, dob.spark_efficiency)
    unit = m.units["torque"]
    a1.set_ylabel(f"indicated torque [{unit}]")
    a1.legend(fontsize=8, loc="lower left")
    a1.set_title(title or f"hil simulate — {m.scenario}", fontsize=10)
    a2.plot(k, ff.air, color="tab:orange", lw=1.0, label="air, feed-forward only")
    a2.plot(k, dob.air, color="tab:blue", lw=1.0, label="air, with observer")
    a2.plot(k, dob.feedforward, color="tab:gray", lw=0.8, ls=":", label="feed-forward c")
    a2.set_ylabel("throttle air [mg/stroke]")
    a2.legend(fontsize=8, loc="lower left")
    a3.plot(k, dob.disturbance, color="tab:red", lw=1.0, label="estimate d̂")
    a3.set_ylabel("d̂ [mg]")
    a3.set_xlabel("stroke k")
    a3.legend(fontsize=8, loc="lower left")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.axvspan(0, result.report.settle_strokes, color="0.9", zorder=-1)
    fig.tight_layout()
    return fig


def plot_bench(run: BenchRun) -> Figure:
    """Bench run: torque against reference and the offline simulation; command, estimate
    and mode (when the ECU ran in this process); latency."""
    m = run.report
    k = np.arange(len(run.torque))
    split = run.spark_efficiency is not None and len(run.spark_efficiency) == len(run.torque)
    fig, axes = plt.subplots(
        4 if split else 3,
        1,
        figsize=(9, 10.5 if split else 8),
        sharex=True,
        gridspec_kw={"height_ratios": [2, 1.5, 1.2, 1] if split else [2, 1.2, 1]},
    )
    a1, a2, a3 = axes[0], axes[-2], axes[-1]
    if split:
        assert run.spark_efficiency is not None
        plot_torque_split(axes[1], k, run.torque, run.spark_efficiency)
    a1.plot(k, run.reference, "k--", lw=1.3, label="torque request (TCU)")
    if run.simulate_torque is not None:
        a1.plot(
            k,
            run.simulate_torque,
            color="tab:orange",
            lw=2.5,
            alpha=0.5,
            label="hil simulate (no bus)",
        )
    a1.plot(
        k,
        run.torque,
        color="tab:blue",
        lw=1.0,
        label=f"bench, {m.interface} (rms err {m.rms_error:.2f}"
        + (
            f"; air path only {m.rms_error_air_only:.2f}, fuel penalty "
            f"{m.fuel_penalty_percent or 0:.2f} %"
            if m.rms_error_air_only is not None
            else ""
        )
        + ")",
    )
    a1.set_ylabel("indicated torque [N·m]")
    a1.legend(fontsize=8, loc="lower left")
    lat = m.latency
    a1.set_title(
        f"hil bench — {m.scenario}, {m.pacing}: {m.strokes_per_s:.0f} strokes/s, "
        f"latency p50 {lat.p50_us or 0:.0f} µs / p99 {lat.p99_us or 0:.0f} µs, "
        f"deadline misses {m.deadline_misses}",
        fontsize=9,
    )
    if run.air_command is not None and run.disturbance is not None and run.mode is not None:
        n = len(run.air_command)
        # the command computed at event k is for segment k+1: drawn where it acts
        a2.plot(k[:n] + 1, run.air_command, color="tab:blue", lw=1.0, label="air command")
        a2.plot(k[:n], run.disturbance, color="tab:red", lw=1.0, label="estimate d̂")
        a2.legend(fontsize=8, loc="lower left")
        a3.step(k[:n], run.mode, where="post", color="tab:green")
        a3.set_yticks([0, 1, 2, 3], ["active", "held", "ff only", "limp"], fontsize=7)
    a2.set_ylabel("air command, estimate d̂ [mg/stroke]")
    a3.set_ylabel("mode")
    a3.set_xlabel("stroke k")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def _shade_invalid(ax: Axes, x: np.ndarray, valid: np.ndarray) -> None:
    """Grey bands where strokes are invalid (dropouts, engine stopped): segment borders."""
    if valid.size != x.size or valid.all():
        return
    bad = ~valid
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(int), [0]])))
    for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(x[i0], x[min(i1, x.size - 1)], color="0.85", lw=0, zorder=-1)


def plot_replay(result: ObserverReplay, title: str = "") -> Figure:
    """Equivalent input against the actual throttle air, and the disturbance (Fig. 11).

    Against time in seconds when the log has a clock (an imported recording), else against
    the stroke index; invalid strokes (segment borders) are shaded.
    """
    s = result.series
    timed = s.t_s.size == s.k.size and bool(np.isfinite(s.t_s).any()) and np.nanmax(s.t_s) > 0
    x = s.t_s if timed else s.k
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    a1.plot(x, s.torque, color="tab:blue", lw=1.0)
    a1.set_ylabel("torque T [N·m]")
    se = result.report.spark_efficiency
    if result.spark_efficiency is not None and se is not None:
        a1.plot(
            x,
            s.torque / result.spark_efficiency,
            color="tab:green",
            lw=0.8,
            label=f"T / η_sp ({se.channel}): what the observer sees",
        )
        a1.legend(fontsize=8, loc="upper left")
        twin = a1.twinx()
        twin.plot(x, result.spark_efficiency, color="tab:red", lw=0.6, alpha=0.6)
        twin.set_ylabel("η_sp [–]", color="tab:red")
    a1.set_title(
        f"hil replay {title} — Fig. 11: equivalent input and disturbance"
        + (f" ({s.segments} segments, {s.strokes_invalid} invalid strokes)" if timed else ""),
        fontsize=10,
    )
    a2.plot(
        x,
        result.equivalent_input,
        color="tab:orange",
        lw=0.6,
        alpha=0.35,
        label="equivalent input G̃_nom⁻¹·T",
    )
    a2.plot(
        x,
        result.equivalent_input_filtered,
        color="tab:orange",
        lw=1.4,
        label="… through Q (what the observer compares)",
    )
    a2.plot(x, result.applied_delayed, color="k", lw=1.2, label="throttle air u[k−d]")
    a2.set_ylabel("air per stroke [mg]")
    a2.legend(fontsize=8, loc="upper left")
    a3.plot(x, result.disturbance, color="tab:red", lw=1.0, label="disturbance d̂ (Q-filtered)")
    iv = result.report.intervention
    if result.intervention_mg is not None and iv is not None:
        corr = "" if iv.correlation is None else f", correlation {iv.correlation:.2f}"
        a3.plot(
            x,
            result.intervention_mg,
            color="k",
            lw=0.8,
            alpha=0.7,
            label=f"intervention −({iv.channel} − torque)/gain [mg]{corr}",
        )
    a3.set_ylabel("disturbance d̂ [mg]")
    a3.set_xlabel("time [s]" if timed else "stroke k")
    a3.legend(fontsize=8, loc="upper left")
    for ax in (a1, a2, a3):
        ax.grid(True, alpha=0.3)
        if s.valid.size == x.size:
            _shade_invalid(ax, x, s.valid)
    fig.tight_layout()
    return fig


def plot_import(log: StrokeLog, title: str = "") -> Figure:
    """An imported recording on crank events: speed, air and torque per stroke against time,
    invalid strokes shaded."""
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    t = log.t_s
    a1.plot(t, log.rpm, color="k", lw=0.8)
    a1.set_ylabel("engine speed [rpm]")
    a1.set_title(
        f"hil import {title}: {len(log)} strokes, {log.segments} segments, "
        f"{log.strokes_invalid} invalid ({log.cylinders} cylinders)",
        fontsize=10,
    )
    a2.plot(t, log.air_mg, color="tab:green", lw=0.8)
    a2.set_ylabel("air per stroke [mg]")
    a3.plot(t, log.torque_nm, color="tab:blue", lw=0.8)
    a3.set_ylabel("torque [N·m]")
    a3.set_xlabel("time [s]")
    for ax in (a1, a2, a3):
        ax.grid(True, alpha=0.3)
        _shade_invalid(ax, t, log.valid)
    fig.tight_layout()
    return fig


def plot_throttle_step(result: ThrottleStep) -> Figure:
    """Fig. 9 (throttle air, torque) and Fig. 10 (actual against nominal, and a zoom)."""
    m = result.report
    k = np.arange(len(result.air))
    k0 = result.step_at
    fig, axes = plt.subplots(4, 1, figsize=(9, 10))
    a1, a2, a3, a4 = axes
    a1.plot(k, result.air, color="k", lw=0.9)
    a1.set_ylabel("m_at [mg/stroke]")
    a1.set_title(
        f"throttle step on the {m.plant} plant — Fig. 9: throttle air and torque", fontsize=10
    )
    a2.plot(k, result.torque, color="tab:blue", lw=0.9)
    a2.set_ylabel("T_gen [N·m]")
    for ax in (a3, a4):
        ax.plot(k, result.torque, color="tab:blue", lw=0.9, label="actual")
        ax.plot(k, result.nominal_torque, color="tab:red", lw=1.2, label="nominal model")
        ax.set_ylabel("T_gen [N·m]")
        ax.legend(fontsize=8, loc="lower right")
    a3.set_title("Fig. 10: actual and nominal torque for the same throttle air", fontsize=10)
    a4.set_xlim(k0 - 20, k0 + 80)
    a4.set_title(f"zoom: strokes {k0 - 20} … {k0 + 80}", fontsize=9)
    a4.set_xlabel("stroke k")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig
