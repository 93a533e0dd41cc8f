"""``hil simulate``: the closed loop without a bus, with and without the observer (and the
open-loop throttle step of Fig. 9–10)."""

from __future__ import annotations

import argparse

from ecu.commandline import add_common, positive_int
from ecu.errors import ConfigError
from ecu.progress import BatchProgress, mark_partial
from hil.commands.common import checked_outputs, commit, config_from
from hil.config import HilConfig
from hil.experiments import throttle_step
from hil.simulation import simulate

HELP = "closed loop without a bus, with and without the observer"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common(p)
    p.add_argument(
        "--strokes", type=positive_int, default=1200, help="strokes to run (default 1200)"
    )


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    if cfg.scenario.kind == "throttle-step":
        return _throttle_step(args, cfg)
    outputs = checked_outputs(args)
    runs = 2 + cfg.spark.enabled  # with observer, feed-forward only (, air path only)
    with BatchProgress.for_command(args, "hil simulate", runs * args.strokes) as progress:
        result = simulate(cfg, args.strokes, on_stroke=progress)
    m = result.report
    data = mark_partial(m.to_json(), progress, args.strokes)
    note = progress.note(m.strokes, args.strokes)
    commit(args, outputs, data, "plot_simulation", result, note=note)
    print(
        f"{m.scenario}: {m.strokes} strokes (metrics after {m.settle_strokes}), "
        f"loop delay {m.loop_delay}, preview {'on' if m.preview else 'off'}"
    )
    print(
        f"  rms error {m.rms_error:.3f} with observer, "
        f"{m.rms_error_feedforward_only:.3f} feed-forward only; "
        f"peak {m.peak_error:.3f} / {m.peak_error_feedforward_only:.3f} "
        f"[{m.units['torque']}]"
    )
    if m.rms_error_air_only is not None and m.peak_error_air_only is not None:
        print(
            f"  torque split: air path only rms {m.rms_error_air_only:.3f}, peak "
            f"{m.peak_error_air_only:.3f}; fuel penalty {m.fuel_penalty_percent or 0:.2f} % "
            f"of the work, {m.spark_limited_strokes} strokes at spark.efficiency_min"
        )
    return progress.status("hil simulate", m.strokes, args.strokes)


def _throttle_step(args: argparse.Namespace, cfg: HilConfig) -> int:
    if not 0 < cfg.scenario.start_stroke < args.strokes - 100:
        raise ConfigError(
            f"scenario.start_stroke = {cfg.scenario.start_stroke} must leave 100 strokes "
            f"after the step within --strokes {args.strokes}"
        )
    outputs = checked_outputs(args)
    result = throttle_step(cfg, args.strokes)
    m = result.report
    commit(args, outputs, m.to_json(), "plot_throttle_step", result)
    print(
        f"throttle step on {m.plant} at stroke {m.step_at}: air {m.air_before_mg:.1f} → "
        f"{m.air_after_mg:.1f} mg, torque {m.torque_before:.1f} → {m.torque_after:.1f} "
        f"N·m (nominal {m.nominal_torque_after:.1f}); 90 % rise in {m.rise_strokes_90} "
        f"strokes (nominal {m.nominal_rise_strokes_90}); actual − nominal rms "
        f"{m.rms_nominal_error:.2f}, peak {m.peak_nominal_error:+.2f} N·m at stroke "
        f"{m.peak_nominal_error_stroke}"
    )
    return 0
