"""Bode plots equivalent to the paper's Fig. 4, 5 and 6."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ecu.analysis.loop import db, frequency_grid
from ecu.analysis.study import loop_for
from ecu.config import Config
from ecu.io import Outputs


def _curves(cfg: Config) -> tuple[np.ndarray, dict[float, dict[str, np.ndarray]]]:
    w = frequency_grid(cfg.analysis.frequencies)
    base = cfg.plant.dem()
    return w, {k: loop_for(cfg, base.perturbed(K=k)).response(w) for k in cfg.analysis.k_act}


def _panel(
    ax: Axes,
    w: np.ndarray,
    curves: dict[float, dict[str, np.ndarray]],
    key: str,
    ks: list[float],
    cfg: Config,
    title: str,
) -> None:
    cmap = plt.get_cmap("viridis")
    for i, k in enumerate(ks):
        ax.semilogx(
            w,
            db(curves[k][key]),
            color=cmap(i / max(1, len(ks) - 1)),
            lw=1.2,
            label=f"K_act={k:.1f}",
        )
    if key == "G_DOB":
        ax.semilogx(w, db(curves[ks[0]]["G_nom"]), "k--", lw=1.5, label="G_nom")
    if key == "q_delta":
        ax.axhline(0.0, color="r", lw=1.0, ls=":", label="|QΔ| = 1")
        ax.set_ylim(-60.0, 10.0)
    ax.axvline(cfg.analysis.bandwidth, color="k", ls=":", lw=1.0)
    ax.set_title(title, fontsize=9)
    ax.set_xlim(w[0], np.pi)
    ax.grid(True, which="both", alpha=0.3)
    ax.set_ylabel("magnitude [dB]")
    ax.legend(fontsize=6, ncol=2)


def figures(cfg: Config) -> dict[str, Figure]:
    """The three figures, each with two panels split as in the paper."""
    w, curves = _curves(cfg)
    ks = list(curves)
    low = [k for k in ks if k <= 0.8 + 1e-9] or ks
    high = [k for k in ks if k > 0.8 + 1e-9]
    out: dict[str, Figure] = {}
    for name, key, title in _SPECS:
        title = title.format(K=cfg.nominal.K)
        fig, axes = plt.subplots(
            2 if high else 1, 1, figsize=(7, 6 if high else 3.5), sharex=True, squeeze=False
        )
        _panel(axes[0][0], w, curves, key, low, cfg, f"{title}: K_act {low[0]:g} … {low[-1]:g}")
        if high:
            _panel(
                axes[1][0], w, curves, key, high, cfg, f"{title}: K_act {high[0]:g} … {high[-1]:g}"
            )
        axes[-1][0].set_xlabel("ω [rad/stroke]  (dotted: ω_b)")
        fig.tight_layout()
        out[name] = fig
    return out


def split_figure(cfg: Config) -> Figure:
    """The torque split's response to the Fig. 2 gear-shift profile on the nominal engine:
    the air torque the throttle prepares, the ignition torque spark retard takes away, the
    total, against the reference and the air path alone."""
    from ecu.control.split import torque_split_response

    r = torque_split_response(cfg)
    k = np.arange(len(r.reference))
    unit = r.units.get("torque", "N·m")
    fig, (a1, a2) = plt.subplots(
        2, 1, figsize=(7, 5.5), sharex=True, gridspec_kw={"height_ratios": [2.2, 1]}
    )
    a1.plot(k, r.reference, "k--", lw=1.2, label="reference (Fig. 2)")
    a1.plot(k, r.air_only_torque, color="0.6", lw=1.2, label="air path alone")
    a1.plot(k, r.air_torque, color="tab:green", lw=1.2, label="air torque T̂_air")
    a1.plot(k, r.total_torque, color="tab:blue", lw=1.6, label="total = air · η_sp")
    a1.fill_between(k, r.total_torque, r.air_torque, color="tab:red", alpha=0.2,
                    label="ignition torque (retard)")  # fmt: skip
    a1.set_ylabel(f"torque [{unit}]")
    a1.set_title(
        f"torque split: air path {r.air_bandwidth:.3f} rad/stroke, ignition path "
        f"{r.ignition_bandwidth:.2f} rad/stroke (ω_b = {r.paper_bandwidth:.3f})",
        fontsize=9,
    )
    a1.legend(fontsize=7, loc="lower right")
    a2.plot(k, r.spark_efficiency, color="tab:red", lw=1.2)
    a2.set_ylabel("spark efficiency η_sp [–]")
    a2.set_xlabel("stroke k")
    for ax in (a1, a2):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def combined_figure(cfg: Config) -> Figure:
    """The three plots in one figure, all K_act in each panel."""
    w, curves = _curves(cfg)
    fig, axes = plt.subplots(3, 1, figsize=(7, 10), sharex=True)
    for ax, (_, key, title) in zip(axes, _SPECS, strict=True):
        _panel(ax, w, curves, key, list(curves), cfg, title.format(K=cfg.nominal.K))
    axes[-1].set_xlabel("ω [rad/stroke]  (dotted: ω_b)")
    fig.tight_layout()
    return fig


_SPECS = (
    ("fig4_gact", "G_act", "Fig. 4  |G_act(e^jω)|"),
    ("fig5_gdob", "G_DOB", "Fig. 5  |G_DOB(e^jω)|, K_nom={K:g}"),
    ("fig6_qdelta", "q_delta", "Fig. 6  |Q(e^jω)Δ(e^jω)|, K_nom={K:g}"),
)


def add_figures(outputs: Outputs, cfg: Config, target: str | Path) -> None:
    """Queue the figures: one file if ``target`` has a figure suffix (.png, .pdf, .svg),
    else four PNGs in that directory (Fig. 4–6 and the torque split; created on commit if
    its parent exists)."""
    t = Path(target)
    if t.suffix.lower() in (".png", ".pdf", ".svg"):
        outputs.add_figure(t, combined_figure(cfg))
        return
    t = outputs.directory(t)  # made on commit, removed again if the command fails
    for name, fig in figures(cfg).items():
        outputs.add_figure(t / f"{name}.png", fig)
    outputs.add_figure(t / "fig2_torque_split.png", split_figure(cfg))
