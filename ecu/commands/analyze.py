"""``ecu analyze``: the paper's frequency-domain study (Fig. 4–6), the robust box, the torque
split and, with ``--samples``, random plants of the box."""

from __future__ import annotations

import argparse
from pathlib import Path

from ecu.analysis.sampling import sample_study
from ecu.analysis.study import ANALYZE_PRESET, analyze
from ecu.commandline import (
    add_common,
    check_workers,
    input_file,
    max_workers,
    positive_float,
    positive_int,
    seed,
)
from ecu.commands.common import config_from
from ecu.control.split import torque_split_response
from ecu.errors import ConfigError
from ecu.extras import require
from ecu.io import Outputs
from ecu.progress import BatchProgress
from ecu.tuning.box import identified_box

HELP = "the paper's frequency-domain study (Fig. 4–6) and more"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common(p)
    p.add_argument(
        "--box",
        type=input_file,
        metavar="IDENTIFY.json",
        help="the uncertainty box of an identification (ecu identify --json) instead of "
        "analysis.box; shows where the paper's and the configured Q lose the small gain",
    )
    p.add_argument(
        "--widen",
        type=positive_float,
        default=None,
        metavar="W",
        help="factor on the identified 95 %% half-widths (default tune.widen)",
    )
    p.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        metavar="N",
        help="also evaluate N random plants of the box (vectorised; with a confidence interval)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of --samples (default 0)")
    p.add_argument(
        "--scheduler", metavar="ADDRESS", help="with --samples: a Dask scheduler, tcp://host:8786"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="with --samples: a LocalCluster of N processes on 127.0.0.1 (at most 4 per "
        f"CPU and 64: {max_workers()} here)",
    )


def run(args: argparse.Namespace) -> int:
    if args.workers is not None:
        check_workers(args.workers)
    cfg = config_from(args, preset=ANALYZE_PRESET)
    outputs = Outputs()
    if args.json:
        outputs.check(args.json)
    if args.plot:
        require("matplotlib", "plots", "a figure (--plot)")
        outputs.directory(args.plot) if Path(args.plot).suffix == "" else outputs.check(args.plot)
    uncertainty = identified_box(cfg, args.box, args.widen)
    # A bar of the stages (stderr, a terminal only); Ctrl-C stops at once, nothing written.
    points = cfg.analysis.box.points
    stages = BatchProgress.for_command(args, "ecu analyze: robust box", points**4,
                                       unit="plants", stoppable=False)  # fmt: skip
    with stages:
        report = analyze(cfg, uncertainty, on_plant=stages)
        data = report.to_json()
        sampled = None
        if args.samples:
            stages.phase("ecu analyze: random plants", args.samples, "plants")
            sampled = sample_study(
                cfg,
                args.samples,
                seed=args.seed,
                scheduler=args.scheduler,
                workers=args.workers,
                on_plant=stages,
            )
            data["samples"] = sampled.to_json()
        elif args.scheduler or args.workers:
            raise ConfigError("--scheduler and --workers go with --samples N (the random sweep)")
        stages.phase("ecu analyze: torque split", None)
        split = torque_split_response(cfg)
        data["torque_split"] = split.to_json()
        outputs.add_json(args.json, data)
        if args.plot:
            from ecu.analysis.plots import add_figures  # matplotlib: only with --plot

            stages.phase("ecu analyze: figures", None)
            add_figures(outputs, cfg, args.plot)
        outputs.commit()
    print(
        f"bandwidth {report.bandwidth:.4f} rad/stroke, loop delay {report.loop_delay}, "
        f"K_nom ≤ {report.k_nom_max_minimum_phase:.3g} for minimum phase"
    )
    print(" K_act  |G_act|@ωb dB  G_DOB/G_nom@ωb dB  sup|QΔ|  small gain")
    for row in report.sweep:
        print(
            f"  {row.K_act:.2f}  {row.gact_db_at_bandwidth:10.2f}  "
            f"{row.gdob_error_db_at_bandwidth:15.2f}  {row.max_abs_q_delta:8.3f}  "
            f"{'ok' if row.small_gain_ok else 'VIOLATED'}"
        )
    box = report.robust_box
    worst = box.worst
    failing = box.cases - box.small_gain_ok_cases
    print(
        f"box of {box.cases} plants: worst sup|QΔ| {worst.max_abs_q_delta:.3f} at "
        + ", ".join(f"{k}={v:.3g}" for k, v in worst.at.to_json().items())
        + f" (ω = {worst.omega:.3f}); small gain "
        + ("holds" if box.small_gain_ok else f"fails in {failing} cases")
    )
    for lim in report.small_gain_limits or ():
        where = ""
        if lim.widening_limit is not None and lim.lost_at is not None:
            at = lim.lost_at
            where = (
                f"; lost when the box is widened beyond ×{lim.widening_limit:.3g}, first at "
                f"K={at.K:.3g}, F={at.F:.3g}, X={at.X:.3g}, eta={at.eta:.3g} (ω = {at.omega:.3f})"
            )
        else:
            where = "; kept up to the physical ranges"
        print(
            f"{lim.label} Q: certified sup|QΔ| {lim.certified_max_abs_q_delta:.3f} over "
            f"{report.box_source}, small gain {'holds' if lim.small_gain_certified else 'FAILS'}"
            + where
        )
    print(
        f"torque split on the Fig. 2 profile: air path bandwidth {split.air_bandwidth:.3f} "
        f"rad/stroke, ignition path {split.ignition_bandwidth:.3f} rad/stroke (one combustion)"
    )
    if sampled is not None:
        lo, hi = sampled.failure_fraction_ci95
        print(
            f"{sampled.samples} random plants of the box: {sampled.small_gain_failures} fail the "
            f"small gain ({100 * sampled.failure_fraction:.3f} %, 95 % interval "
            f"{100 * lo:.3f} … {100 * hi:.3f} %); sup|QΔ| p99 {sampled.max_abs_q_delta['p99']:.3f}"
        )
    return 0
