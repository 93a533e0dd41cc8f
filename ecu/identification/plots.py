"""Figures of ``ecu identify --plot DIR``: measured against simulated torque, residuals,
parameter confidence."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ecu.extras import require
from ecu.identification.report import IdentificationReport

if TYPE_CHECKING:
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure
else:  # the figures draw off screen; matplotlib is the ``plots`` extra
    require("matplotlib", "plots", "ecu identify --plot").use("Agg")
    plt = require("matplotlib.pyplot", "plots", "ecu identify --plot")

__all__ = ["figures"]

COLUMNS = 2000
"""Columns a long series is drawn in: the min and max of each (a figure is some 1 000
pixels wide), so that a figure holds a few thousand points, not every stroke of the log."""


def _envelope(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stroke number and value to draw ``y`` with: all of it when short, else the min and
    max of each of :data:`COLUMNS` runs of strokes."""
    k = np.arange(y.size)
    if y.size <= 2 * COLUMNS:
        return k, y
    start = np.linspace(0, y.size, COLUMNS + 1).astype(np.int64)[:-1]
    lo, hi = np.minimum.reduceat(y, start), np.maximum.reduceat(y, start)
    return np.repeat(k[start], 2), np.column_stack([lo, hi]).ravel()


def _fit_figure(r: IdentificationReport) -> Figure:
    y = np.asarray(r.series["measured"])
    yh = np.asarray(r.series["simulated"])
    yb = np.asarray(r.series["baseline"])
    u = np.asarray(r.series["air"])
    k = np.arange(y.size)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8))
    ax = axes[0]
    ax.plot(*_envelope(y), color="0.3", lw=0.8, label="measured")
    fit = f"DEM, d = {r.d} (fit {r.fit_percent:.1f} %)"
    ax.plot(*_envelope(yh), color="C0", lw=0.8, label=fit)
    base = f"static gain ({r.baseline_fit_percent:.1f} %)"
    ax.plot(*_envelope(yb), color="C1", lw=0.6, alpha=0.8, label=base)
    ax.set_ylabel("torque [N·m]")
    ax.set_title(f"{', '.join(r.logs)}: {r.strokes_used} strokes used", fontsize=9)
    ax.legend(fontsize=7)
    # a zoom on the largest air transient
    j = int(np.argmax(np.abs(np.diff(u)))) if u.size > 1 else 0
    a, b = max(0, j - 60), min(y.size, j + 140)
    ax = axes[1]
    ax.plot(k[a:b], y[a:b], "o-", color="0.3", ms=2, lw=0.8, label="measured")
    ax.plot(k[a:b], yh[a:b], color="C0", lw=1.2, label="DEM")
    ax.plot(k[a:b], yb[a:b], color="C1", lw=1.0, label="static gain")
    ax.set_ylabel("torque [N·m]")
    ax.set_title("around the largest air step", fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[2]
    ax.plot(k[a:b], u[a:b], color="C2", lw=1.0)
    ax.set_ylabel("air [mg/stroke]")
    ax.set_xlabel("stroke (used strokes, segments joined)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def _residual_figure(r: IdentificationReport) -> Figure:
    e = np.asarray(r.series["measured"]) - np.asarray(r.series["simulated"])
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    axes[0].plot(*_envelope(e), lw=0.6, color="C3")
    axes[0].set_title(f"residual, rms {r.rms_residual_nm:.3g} N·m", fontsize=9)
    axes[0].set_xlabel("stroke")
    axes[0].set_ylabel("N·m")
    axes[1].hist(e, bins=60, color="C3", alpha=0.8)
    axes[1].set_title("distribution", fontsize=9)
    lags = np.arange(0, min(200, max(2, e.size // 4)))
    ec = e - e.mean()
    den = float(ec @ ec) or 1.0
    acf = np.array([float(ec[: ec.size - m] @ ec[m:]) / den for m in lags])
    axes[2].stem(lags, acf, markerfmt=" ", basefmt="k-")
    bound = 1.96 / math.sqrt(max(e.size, 1))
    axes[2].axhline(bound, color="k", ls=":", lw=0.8)
    axes[2].axhline(-bound, color="k", ls=":", lw=0.8)
    axes[2].set_title("autocorrelation (white: within the dotted band)", fontsize=9)
    axes[2].set_xlabel("lag [strokes]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def _confidence_figure(r: IdentificationReport) -> Figure:
    names = [n for n in r.parameters if n in r.confidence_95]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for i, name in enumerate(names):
        v = r.parameters[name]
        ci = r.confidence_95[name]
        scale = abs(v) if v != 0.0 else 1.0
        for dx, hw, color, label in (
            (-0.15, ci.jacobian, "C0", "Jacobian"),
            (0.0, ci.bootstrap, "C1", "block bootstrap"),
            (0.15, ci.half_width, "k", "used (max + quantisation)"),
        ):
            if hw is None:
                continue
            h = min(hw / scale, 2.0) if math.isfinite(hw) else 2.0
            ax.errorbar(
                i + dx,
                0.0,
                yerr=h,
                fmt="o",
                color=color,
                ms=3,
                capsize=3,
                label=label if i == 0 else None,
            )
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels([f"{n}\n{r.parameters[n]:.4g}" for n in names], fontsize=8)
    ax.set_ylabel("95 % half-width / |value|")
    ax.set_title("parameter confidence (relative; clipped at 2)", fontsize=9)
    ax.axhline(0.0, color="0.5", lw=0.5)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def figures(report: IdentificationReport) -> dict[str, Figure]:
    """``identify_fit``, ``identify_residuals``, ``identify_confidence``."""
    return {
        "identify_fit": _fit_figure(report),
        "identify_residuals": _residual_figure(report),
        "identify_confidence": _confidence_figure(report),
    }
