"""Figure of ``ecu tune-q --plot DIR``: rejection and robustness of the tuned and the paper's
Q over the box."""

from __future__ import annotations

import math

import numpy as np

from ecu.extras import require
from ecu.lti import TransferFunction
from ecu.model import DemParameters
from ecu.tuning.box import UncertaintyBox
from ecu.tuning.certify import delta_envelope
from ecu.tuning.report import TuneReport
from ecu.tuning.synth import HALF_POWER

matplotlib = require("matplotlib", "plots", "a figure (--plot)")  # one line if it is missing
matplotlib.use("Agg")  # headless: figures are written to files
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

__all__ = ["figures"]


def figures(report: TuneReport, nominal: DemParameters, box: UncertaintyBox) -> dict[str, Figure]:
    """``tune_q``: |1 − Q e^{−jωL}| and max over the box of |QΔ|, tuned and paper's Q."""
    w = np.geomspace(1e-3, math.pi, 1500)
    env = delta_envelope(nominal, box, w, 5)
    L = report.loop_delay
    qs = {
        f"tuned (order {report.order})": (
            TransferFunction(report.q_num, report.q_den),
            "C0",
            report.bandwidth,
        ),
        "paper 0.3/(1 − 0.7 z⁻¹)": (
            TransferFunction(report.paper_q.q_num, report.paper_q.q_den),
            "C1",
            report.paper_q.bandwidth,
        ),
    }
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for label, (q, color, bw) in qs.items():
        qw = q.freqresp(w)
        s = np.abs(1.0 - qw * np.exp(-1j * w * L))
        axes[0].semilogx(
            w, 20 * np.log10(np.maximum(s, 1e-9)), color=color, label=f"{label}: ω_B = {bw:.3f}"
        )
        axes[0].axvline(bw, color=color, ls=":", lw=1.0)
        axes[1].semilogx(w, np.abs(qw) * env, color=color, label=label)
    axes[0].axhline(20 * np.log10(HALF_POWER), color="k", ls="--", lw=0.8, label="−3 dB")
    axes[0].set_ylabel("|1 − Q e^{−jωL}| [dB]")
    axes[0].set_ylim(-40, 12)
    axes[0].set_title(f"disturbance rejection, L = {L}", fontsize=9)
    axes[1].axhline(report.margin, color="k", ls="--", lw=0.8, label=f"margin {report.margin:g}")
    axes[1].axhline(1.0, color="r", ls=":", lw=0.8, label="small gain")
    axes[1].set_ylabel("max over box |QΔ|")
    axes[1].set_xlabel("ω [rad/stroke]")
    ranges = ", ".join(f"{k} {v[0]:.3g}…{v[1]:.3g}" for k, v in report.box.items() if k != "source")
    axes[1].set_title(
        f"box {ranges}; "
        f"certified sup {report.certified_max_abs_q_delta:.3f} (paper "
        f"{report.paper_q.certified_max_abs_q_delta:.3f})",
        fontsize=8,
    )
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return {"tune_q": fig}
