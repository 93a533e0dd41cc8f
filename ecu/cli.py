"""The ``ecu`` command: the controller's side — the paper's analysis and the ECU node."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from ecu.commandline import (
    OneLineParser,
    add_common,
    config_from,
    positive_int,
    run,
    without_mdf_support,
)
from ecu.config import PAPER_PRESET, Config
from ecu.errors import ConfigError
from ecu.io import Outputs


def _analyze(args: argparse.Namespace) -> int:
    from ecu.analysis.study import analyze

    cfg: Config = config_from(args, preset=ANALYZE_PRESET)
    outputs = Outputs()
    if args.json:
        outputs.check(args.json)
    if args.plot:
        outputs.directory(args.plot) if Path(args.plot).suffix == "" else outputs.check(args.plot)
    report = analyze(cfg)
    outputs.add_json(args.json, report.to_json())
    if args.plot:
        from ecu.analysis.plots import add_figures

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
    return 0


def _run(args: argparse.Namespace) -> int:
    without_mdf_support(args.log)  # before python-can is imported: a faster node start
    import can

    from ecu.bus.frames import ThrottleAirCommand
    from ecu.node import EcuApplication, serve
    from ecu.node.bus import open_node_bus, set_receive_buffer
    from ecu.node.process import StopFlag, announce_ready
    from ecu.node.recorder import FrameRecorder

    cfg: Config = config_from(args)
    codec = None
    if args.dbc or args.mapping:
        from ecu.bus.matrix import MappedCodec, load_matrix_mapping

        if not (args.dbc and args.mapping):
            raise ConfigError("--dbc and --mapping go together (the user's DBC and its mapping)")
        codec = MappedCodec(args.dbc, load_matrix_mapping(args.mapping))
    app = EcuApplication(cfg, codec, keep_log=False)
    outputs = Outputs()
    if args.json:
        outputs.check(args.json)
    recorder = FrameRecorder(args.log)  # a bad path fails here, before the bus opens
    stop = StopFlag(args.idle_timeout)
    try:
        bus = open_node_bus(cfg)
    except BaseException:
        recorder.close(False)
        raise
    rcvbuf = set_receive_buffer(bus, cfg.ecu.receive_buffer_bytes)
    command_id = app.codec.frame_id(ThrottleAirCommand)
    announce_ready()
    ok = False
    try:

        def done() -> bool:
            return (
                stop.signalled
                or stop.idle()
                or (args.strokes is not None and app.strokes >= args.strokes)
            )

        def seen(msg: can.Message) -> None:
            stop.received()
            recorder(msg)

        stats = serve(bus, app, stop=done, measured_id=command_id, on_receive=seen)
        ok = True
    finally:
        bus.shutdown()
        recorder.close(ok)
    report = app.report()
    report.latency = stats.latency_summary()
    report.send_errors = stats.send_errors
    report.stopped_by = stop.reason or "strokes"
    report.receive_buffer_bytes = rcvbuf
    outputs.add_json(args.json, report.to_json())
    outputs.commit()
    brief = {"strokes": report.strokes, "final_mode": report.final_mode}
    print(json.dumps({**brief, "latency": report.latency.to_json()}))
    return 0


ANALYZE_PRESET = {**PAPER_PRESET, "plant": {**PAPER_PRESET["plant"], "eta": 0.4}}
"""§4.3: H_u = 1, loop delay d, actual X 0.07, F 0.7, η 0.4 with K_act swept."""


def build(parser: OneLineParser) -> None:
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    p = sub.add_parser("analyze", help="the paper's frequency-domain study (Fig. 4–6) and more")
    add_common(p)
    p.set_defaults(func=_analyze)

    p = sub.add_parser("run", help="the ECU node on a python-can bus (crank-event driven)")
    add_common(p, plot=False)
    p.add_argument("--strokes", type=positive_int, default=None, help="stop after N strokes")
    p.add_argument(
        "--idle-timeout",
        type=float,
        default=None,
        metavar="S",
        help="stop when the bus has been quiet for S seconds",
    )
    p.add_argument("--log", metavar="FILE", help="record every frame the ECU receives")
    p.add_argument("--dbc", metavar="FILE.dbc", help="run on this CAN matrix (with --mapping)")
    p.add_argument(
        "--mapping",
        metavar="FILE.toml",
        help="which Message.Signal of --dbc carries torque, air, speed, request and command",
    )
    p.set_defaults(func=_run)


def main(argv: Sequence[str] | None = None) -> int:
    return run("ecu", build, argv)


if __name__ == "__main__":
    sys.exit(main())
