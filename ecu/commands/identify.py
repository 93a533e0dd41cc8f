"""``ecu identify``: the nominal DEM (X, F, K, η, d) fitted to stroke logs, with 95 %
intervals, and the ``[nominal]`` section ``--config`` takes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ecu.commandline import (
    add_common,
    count,
    finite_float,
    input_file,
    non_negative_float,
    output_file,
    seed,
    whole_number,
)
from ecu.commands.common import calibration_outputs, config_from, write_text
from ecu.identification import IdentifyError, IdentifyOptions, identify, read_stroke_log
from ecu.identification.export import nominal_toml
from ecu.identification.logs import MAX_STROKES
from ecu.progress import BatchProgress
from ecu.strokelog import StrokeLog

HELP = "the nominal DEM (X, F, K, η, d) fitted to stroke logs, with 95 %% intervals"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common(p, json=False, plot=False)
    p.add_argument(
        "logs", nargs="+", type=input_file, metavar="STROKELOG", help="stroke logs (.parquet)"
    )
    p.add_argument("--validate", nargs="+", type=input_file, metavar="STROKELOG",
                   help="stroke logs to evaluate the fit on")  # fmt: skip
    p.add_argument("--json", required=True, type=output_file, metavar="OUT.json",
                   help="write the results")  # fmt: skip
    p.add_argument("--toml", type=output_file, metavar="OUT.toml",
                   help="write the [nominal] section --config takes")  # fmt: skip
    p.add_argument("--plot", type=output_file, metavar="DIR", help="write the figures into DIR")
    p.add_argument(
        "--torque",
        metavar="CHANNEL",
        help="fit this column of the log instead of torque_nm (ME7: mibas_w, the basic torque)",
    )
    p.add_argument(
        "--torque-scale",
        type=finite_float,
        default=1.0,
        metavar="NM",
        help="N·m per unit of --torque (ME7's %%: MDNORM/100, e.g. 6)",
    )
    p.add_argument(
        "--torque-resolution",
        type=non_negative_float,
        default=None,
        metavar="NM",
        help="quantisation step of the torque (default: the DBC's for our CAN logs, else 0)",
    )
    p.add_argument(
        "--offset", action="store_true", help="fit an affine torque offset (brake torque)"
    )
    p.add_argument(
        "--speed-scheduled",
        action="store_true",
        help="schedule the film over speed: fit τ_f, F = exp(−4π/(ω_e τ_f)) per stroke",
    )
    p.add_argument(
        "--max-delay",
        type=whole_number(1, 16, "the largest candidate delay"),
        default=6,
        metavar="D",
        help="candidate delays 1…D",
    )
    p.add_argument(
        "--bootstrap",
        type=count,
        default=100,
        metavar="N",
        help="block-bootstrap refits (0: Jacobian intervals only; default 100)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the bootstrap")
    p.add_argument(
        "--max-strokes",
        type=whole_number(1000, 10_000_000, "a stroke count"),
        default=None,
        metavar="N",
        help="most valid strokes read and fitted per log (default 500000; beyond, whole "
        "segments spread over the log, with a warning): bounds the memory",
    )


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    outputs = calibration_outputs(args)
    max_strokes = args.max_strokes or MAX_STROKES

    def read(path: str) -> StrokeLog:
        # batch by batch, without the extra channels, at most max_strokes valid strokes
        return read_stroke_log(
            path,
            torque_channel=args.torque,
            torque_scale=args.torque_scale,
            torque_resolution=args.torque_resolution,
            max_strokes=max_strokes,
            extra=False,
        )

    logs = [read(p) for p in args.logs]
    validation = [read(p) for p in args.validate or []]
    opts = IdentifyOptions(
        Hu=cfg.nominal.Hu,
        afr=cfg.nominal.afr,
        delays=tuple(range(1, args.max_delay + 1)),
        offset=args.offset,
        speed_scheduled=args.speed_scheduled,
        bootstrap=args.bootstrap,
        seed=args.seed,
        max_strokes=max_strokes,
    )
    bar = BatchProgress.for_command(
        args, "ecu identify: fit and bootstrap", opts.bootstrap, unit="refits", stoppable=False
    )
    with bar:
        report = identify(logs, validation, opts, on_refit=bar)
    outputs.add_json(args.json, report.to_json())
    refused: IdentifyError | None = None
    if args.toml:
        try:
            text = nominal_toml(report, args.json)  # refuses what --config would refuse
        except IdentifyError as exc:
            refused = exc  # the JSON (nominal_refused) and the figures are written all the same
        else:
            outputs.add(args.toml, lambda p: write_text(p, text))
    if args.plot:
        from ecu.identification.plots import figures  # matplotlib: only with --plot

        for name, fig in figures(report).items():
            outputs.add_figure(Path(args.plot) / f"{name}.png", fig)
    outputs.commit()
    if refused is not None:
        raise IdentifyError(f"{refused}; the results are in {args.json}") from None
    p = report.parameters
    ci = report.confidence_95
    fitted = ", ".join(
        f"{name} {p[name]:.4g} ± {ci[name].half_width:.2g}" for name in p if name in ci
    )
    print(
        f"{', '.join(report.logs)}: {report.strokes_used} strokes in {report.segments_used} "
        f"segments, {report.cylinders} cylinders; d = {report.d}; {fitted} (95 %)"
    )
    print(
        f"  fit {report.fit_percent:.2f} % (static gain, same delay: "
        f"{report.baseline_fit_percent:.2f} %)"
        + "".join(
            f"; {name}: {v:.2f} % (static {b:.2f} %)"
            for name, v, b in zip(
                report.validation_logs,
                report.validation_fit_percent,
                report.baseline_validation_fit_percent,
                strict=True,
            )
        )
    )
    if not report.converged:
        print(
            f"ecu identify: did not converge; the best fit found is {report.fit_percent:.2f} %",
            file=sys.stderr,
        )
    for w in report.warnings:
        print(f"  warning: {w}", file=sys.stderr)
    return 0
