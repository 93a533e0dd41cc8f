"""Bode plots equivalent to the paper's Fig. 4, 5 and 6 (magnitude and phase), and the
figure helpers every command's plots share: the min/max envelope that keeps 10⁵ strokes
readable, shaded spans (fault windows, modes, invalid strokes), a stroke axis beside a time
axis, legends placed off the curves.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ecu.analysis.loop import db, frequency_grid
from ecu.analysis.study import loop_for
from ecu.config import Config
from ecu.control.split import torque_split_response
from ecu.extras import require
from ecu.io import Outputs

matplotlib = require("matplotlib", "plots", "a figure (--plot)")  # one line if it is missing
matplotlib.use("Agg")  # headless: figures are written to files
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

COLUMNS = 1000
"""Pixel columns a long series is reduced to (a figure 9 in wide at 110 dpi has ~1000)."""


# -- figure helpers shared by the ecu and hil plots -----------------------------------------


def envelope(
    x: ArrayLike, y: ArrayLike, columns: int = COLUMNS
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A long series reduced to its min/max envelope: per column of ``len(x)/columns``
    points, the smallest and the largest value, in the order they occur.

    Drawn as a line it looks as the full series would (every peak is kept, nothing is
    averaged away) with at most ``2·columns`` points. Shorter series are returned as they
    are; NaN stays a gap (a column with no finite value gives one NaN).

    Parameters
    ----------
    x, y : array_like
        Abscissa (increasing, e.g. stroke or time) and values, of the same length.
    columns : int
        Columns to reduce to.
    """
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    n = ya.size
    if n <= 2 * columns:
        return xa, ya
    width = -(-n // columns)  # points per column, rounded up
    cols = -(-n // width)
    pad = cols * width - n
    yp = np.concatenate([ya, np.full(pad, np.nan)]).reshape(cols, width)
    finite = np.isfinite(yp)
    any_finite = finite.any(axis=1)
    i_min = np.argmin(np.where(finite, yp, np.inf), axis=1)
    i_max = np.argmax(np.where(finite, yp, -np.inf), axis=1)
    first = np.minimum(i_min, i_max)
    second = np.maximum(i_min, i_max)
    base = np.arange(cols) * width
    idx = np.stack([base + first, base + second], axis=1).reshape(-1)
    keep = np.repeat(any_finite, 2)
    xs = xa[np.minimum(idx, n - 1)]
    ys = np.where(keep, ya[np.minimum(idx, n - 1)], np.nan)
    # a column of NaN only: one gap point (two would draw nothing different)
    drop = np.zeros(idx.size, dtype=bool)
    drop[1::2] = ~any_finite
    return xs[~drop], ys[~drop]


def band(
    x: ArrayLike, y: ArrayLike, columns: int = COLUMNS
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per column of ``len(x)/columns`` points: its first abscissa, the smallest and the
    largest value (NaN for a column without a finite value)."""
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    n = ya.size
    width = max(1, -(-n // columns))
    cols = -(-n // width)
    pad = cols * width - n
    yp = np.concatenate([ya, np.full(pad, np.nan)]).reshape(cols, width)
    finite = np.isfinite(yp).any(axis=1)
    lo = np.full(cols, np.nan)
    hi = np.full(cols, np.nan)
    lo[finite] = np.nanmin(yp[finite], axis=1)
    hi[finite] = np.nanmax(yp[finite], axis=1)
    return xa[np.arange(cols) * width], lo, hi


def plot_series(ax: Axes, x: ArrayLike, y: ArrayLike, *args: Any, **kwargs: Any) -> Any:
    """``ax.plot`` of ``(x, y)``; a series longer than ``2·COLUMNS`` points is drawn as its
    min/max band per pixel column (:func:`band`, translucent so that overlapping series
    stay apart), every extreme kept. Returns the legend's line."""
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    if ya.size <= 2 * COLUMNS:
        return ax.plot(xa, ya, *args, **kwargs)
    (line,) = ax.plot([], [], *args, **kwargs)  # the legend entry and the colour
    xc, lo, hi = band(xa, ya)
    alpha = min(0.45, float(kwargs.get("alpha") or 1.0) * 0.45)
    ax.fill_between(xc, lo, hi, color=line.get_color(), alpha=alpha, lw=0.4,
                    edgecolor=line.get_color())  # fmt: skip
    return [line]


def spans(mask: ArrayLike) -> list[tuple[int, int]]:
    """The runs of true values: ``(first, end)`` index pairs, ``end`` exclusive."""
    m = np.asarray(mask, dtype=bool)
    if m.size == 0:
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], m.astype(np.int8), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def merge_spans(runs: Sequence[tuple[int, int]], gap: int) -> list[tuple[int, int]]:
    """Runs closer than ``gap`` joined (10⁵ strokes of flickering flags as a few bands)."""
    out: list[tuple[int, int]] = []
    for a, b in runs:
        if out and a - out[-1][1] < gap:
            out[-1] = (out[-1][0], b)
        else:
            out.append((a, b))
    return out


def shade(
    ax: Axes,
    x: ArrayLike,
    runs: Sequence[tuple[int, int]],
    *,
    color: str = "0.85",
    alpha: float = 1.0,
    label: str | None = None,
) -> list[Any]:
    """Shade index runs ``(first, end)`` of the abscissa ``x`` (a band from ``x[first]`` to
    ``x[end]``, the last point where ``end`` runs past it); the first band carries
    ``label``."""
    xa = np.asarray(x, dtype=float)
    out: list[Any] = []
    if xa.size == 0:
        return out
    for i, (a, b) in enumerate(runs):
        x0 = xa[min(a, xa.size - 1)]
        x1 = xa[min(b, xa.size - 1)]
        name = label if i == 0 else None
        out.append(ax.axvspan(x0, x1, color=color, alpha=alpha, lw=0, zorder=-1, label=name))
    return out


def stroke_axis(ax: Axes, t_s: ArrayLike, k: ArrayLike) -> Any:
    """A secondary x axis on top with the stroke index, for an axis in seconds (a recorded
    log's clock); none when the time is not increasing."""
    t = np.asarray(t_s, dtype=float)
    kk = np.asarray(k, dtype=float)
    ok = np.isfinite(t)
    t, kk = t[ok], kk[ok]
    if t.size < 2 or not (np.all(np.diff(t) > 0) and np.all(np.diff(kk) > 0)):
        return None

    def to_k(v: Any) -> Any:
        return _interp(v, t, kk)

    def to_t(v: Any) -> Any:
        return _interp(v, kk, t)

    sec = ax.secondary_xaxis("top", functions=(to_k, to_t))
    sec.set_xlabel("stroke k [–]", fontsize=8)
    sec.tick_params(labelsize=7)
    return sec


def _interp(v: Any, xp: NDArray[np.float64], fp: NDArray[np.float64]) -> Any:
    """``np.interp``, extrapolated linearly beyond the ends (an axis's margins)."""
    x = np.asarray(v, dtype=float)
    out = np.interp(x, xp, fp)
    lo, hi = x < xp[0], x > xp[-1]
    out = np.where(lo, fp[0] + (x - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0]), out)
    return np.where(hi, fp[-1] + (x - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2]), out)


def legend_outside(ax: Axes, **kwargs: Any) -> Any:
    """The legend to the right of the axes, off the curves."""
    kwargs.setdefault("fontsize", 7)
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kwargs)


# -- Bode plots --------------------------------------------------------------------------------


def _curves(cfg: Config) -> tuple[np.ndarray, dict[float, dict[str, np.ndarray]]]:
    w = frequency_grid(cfg.analysis.frequencies)
    base = cfg.plant.dem()
    return w, {k: loop_for(cfg, base.perturbed(K=k)).response(w) for k in cfg.analysis.k_act}


def describe(cfg: Config) -> str:
    """The plant and configuration of a figure's title: nominal model, Q, loop delay."""
    n = cfg.nominal
    o = cfg.observer
    q = f"Q = [{', '.join(f'{c:g}' for c in o.q_num)}]/[{', '.join(f'{c:g}' for c in o.q_den)}]"
    return (
        f"DEM nominal K {n.K:g}, X {n.X:g}, F {n.F:g}, η {n.eta:g}, {n.cylinders} cyl; {q}; "
        f"loop delay {n.d + o.transport_delay} strokes"
    )


def _panel(
    ax: Axes,
    phase_ax: Axes | None,
    w: np.ndarray,
    curves: dict[float, dict[str, np.ndarray]],
    key: str,
    ks: list[float],
    cfg: Config,
    title: str,
) -> None:
    cmap = plt.get_cmap("viridis")
    for i, k in enumerate(ks):
        color = cmap(i / max(1, len(ks) - 1))
        h = curves[k][key]
        ax.semilogx(w, db(h), color=color, lw=1.2, label=f"K_act = {k:.1f}")
        if phase_ax is not None and np.max(np.abs(h)) > 1e-9:  # (QΔ = 0 at K_act = K_nom)
            phase_ax.semilogx(w, np.degrees(np.unwrap(np.angle(h))), color=color, lw=1.2)
    if key == "G_DOB":
        g_nom = curves[ks[0]]["G_nom"]
        ax.semilogx(w, db(g_nom), "k--", lw=1.5, label="G_nom")
        if phase_ax is not None:
            phase_ax.semilogx(w, np.degrees(np.unwrap(np.angle(g_nom))), "k--", lw=1.5)
    if key == "q_delta":
        ax.axhline(0.0, color="r", lw=1.0, ls=":", label="|QΔ| = 1 (small gain)")
        ax.set_ylim(-60.0, 10.0)
    for a in (ax, phase_ax):
        if a is None:
            continue
        a.axvline(cfg.analysis.bandwidth, color="k", ls=":", lw=1.0)
        a.set_xlim(w[0], np.pi)
        a.grid(True, which="both", alpha=0.3)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel("magnitude [dB]")
    if phase_ax is not None:
        phase_ax.set_ylabel("phase [°]")
    legend_outside(ax, fontsize=6)


def figures(cfg: Config) -> dict[str, Figure]:
    """The three figures, magnitude and phase, the K_act split in two groups as in the
    paper."""
    w, curves = _curves(cfg)
    ks = list(curves)
    low = [k for k in ks if k <= 0.8 + 1e-9] or ks
    high = [k for k in ks if k > 0.8 + 1e-9]
    groups = [low, high] if high else [low]
    out: dict[str, Figure] = {}
    for name, key, title in _SPECS:
        title = title.format(K=cfg.nominal.K)
        fig, axes = plt.subplots(
            2 * len(groups),
            1,
            figsize=(8.5, 4.2 * len(groups)),
            sharex=True,
            squeeze=False,
            gridspec_kw={"height_ratios": [1.6, 1] * len(groups)},
        )
        for i, group in enumerate(groups):
            _panel(
                axes[2 * i][0],
                axes[2 * i + 1][0],
                w,
                curves,
                key,
                group,
                cfg,
                f"{title}: K_act {group[0]:g} … {group[-1]:g}",
            )
        axes[-1][0].set_xlabel("frequency ω [rad/stroke]  (dotted: ω_b)")
        fig.suptitle(describe(cfg), fontsize=8)
        fig.tight_layout()
        out[name] = fig
    return out


def split_figure(cfg: Config) -> Figure:
    """The torque split's response to the Fig. 2 gear-shift profile on the nominal engine:
    the air torque the throttle prepares, the ignition torque spark retard takes away, the
    total, against the reference and the air path alone."""
    r = torque_split_response(cfg)
    k = np.arange(len(r.reference))
    unit = r.units.get("torque", "N·m")
    fig, (a1, a2) = plt.subplots(
        2, 1, figsize=(8.5, 5.5), sharex=True, gridspec_kw={"height_ratios": [2.2, 1]}
    )
    a1.plot(k, r.reference, "k--", lw=1.2, label="reference (Fig. 2)")
    a1.plot(k, r.air_only_torque, color="0.6", lw=1.2, label="air path alone")
    a1.plot(k, r.air_torque, color="tab:green", lw=1.2, label="air torque T̂_air")
    a1.plot(k, r.total_torque, color="tab:blue", lw=1.6, label="total = air · η_sp")
    a1.fill_between(k, r.total_torque, r.air_torque, color="tab:red", alpha=0.2,
                    label="ignition torque (retard)")  # fmt: skip
    a1.set_ylabel(f"indicated torque T [{unit}]")
    a1.set_title(
        f"torque split on the nominal engine: air path {r.air_bandwidth:.3f} rad/stroke, "
        f"ignition path {r.ignition_bandwidth:.2f} rad/stroke (ω_b = {r.paper_bandwidth:.3f} "
        "rad/stroke)",
        fontsize=9,
    )
    legend_outside(a1)
    a2.plot(k, r.spark_efficiency, color="tab:red", lw=1.2)
    a2.set_ylabel("spark efficiency η_sp [–]")
    a2.set_xlabel("stroke k [–]")
    for ax in (a1, a2):
        ax.grid(True, alpha=0.3)
    fig.suptitle(describe(cfg), fontsize=8)
    fig.tight_layout()
    return fig


def combined_figure(cfg: Config) -> Figure:
    """The three plots in one figure (magnitude and phase), all K_act in each panel."""
    w, curves = _curves(cfg)
    fig, axes = plt.subplots(
        6, 1, figsize=(8.5, 14), sharex=True, gridspec_kw={"height_ratios": [1.6, 1] * 3}
    )
    for i, (_, key, title) in enumerate(_SPECS):
        _panel(
            axes[2 * i], axes[2 * i + 1], w, curves, key, list(curves), cfg,
            title.format(K=cfg.nominal.K),
        )  # fmt: skip
    axes[-1].set_xlabel("frequency ω [rad/stroke]  (dotted: ω_b)")
    fig.suptitle(describe(cfg), fontsize=8)
    fig.tight_layout()
    return fig


_SPECS = (
    ("fig4_gact", "G_act", "Fig. 4  G_act(e^jω)"),
    ("fig5_gdob", "G_DOB", "Fig. 5  G_DOB(e^jω), K_nom = {K:g}"),
    ("fig6_qdelta", "q_delta", "Fig. 6  Q(e^jω)Δ(e^jω), K_nom = {K:g}"),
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
