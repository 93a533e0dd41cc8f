"""The ``ecu`` command: the controller's side — the paper's analysis and the ECU node."""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ecu.commandline import (
    OneLineParser,
    add_bus_options,
    add_common,
    add_idle_timeout,
    check_workers,
    config_from,
    count,
    finite_float,
    input_file,
    input_text,
    max_workers,
    non_negative_float,
    output_file,
    positive_float,
    positive_int,
    run,
    seed,
    whole_number,
    without_mdf_support,
)
from ecu.errors import ConfigError
from ecu.io import Outputs

if TYPE_CHECKING:
    from ecu.config import Config
    from ecu.identify import StrokeData
    from ecu.tune.box import UncertaintyBox


def _identified_box(cfg: Config, path: str | None, widen: float | None) -> UncertaintyBox | None:
    """The identified box: ``path`` (an ``ecu identify`` JSON), else ``tune.identified`` when
    ``tune.box = "identified"``; widened by ``widen`` (default ``tune.widen``)."""
    from ecu.tune.box import UncertaintyBox

    source = path or (cfg.tune.identified if cfg.tune.box == "identified" else None)
    if source is None:
        return None
    factor = cfg.tune.widen if widen is None else widen
    if not (math.isfinite(factor) and factor > 0.0):
        raise ConfigError(f"--widen must be a positive number, got {factor!r}")
    p = Path(source)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read the identification {source!r}: {exc.strerror}") from None
    except (ValueError, UnicodeDecodeError):
        raise ConfigError(f"{source!r} is not JSON (an ecu identify --json output)") from None
    try:
        box = UncertaintyBox.from_identify_json(
            data, factor, source=f"identified: {p.name}", spread=cfg.tune.spread.model_dump()
        )
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{source!r}: {str(exc).splitlines()[0]}") from None
    nominal = cfg.nominal.dem()
    if nominal.cylinders != box.base.cylinders:
        raise ConfigError(
            f"{source!r} is of a {box.base.cylinders}-cylinder engine, nominal.cylinders = "
            f"{nominal.cylinders}: use the [nominal] of ecu identify --toml"
        )
    off = [
        name
        for name in ("K", "F", "X", "eta")
        if not box.ranges[name][0] - 1e-12 <= getattr(nominal, name) <= box.ranges[name][1] + 1e-12
    ] + [name for name in ("Hu", "afr", "d") if getattr(nominal, name) != getattr(box.base, name)]
    if off:
        warnings.warn(
            f"the nominal model lies outside the identified box in {', '.join(off)}: "
            "is --config the [nominal] of ecu identify --toml?",
            stacklevel=2,
        )
    return box


def _analyze(args: argparse.Namespace) -> int:
    from ecu.analysis.study import analyze

    if args.workers is not None:
        check_workers(args.workers)
    cfg: Config = config_from(args, preset=analyze_preset())
    outputs = Outputs()
    if args.json:
        outputs.check(args.json)
    if args.plot:
        outputs.directory(args.plot) if Path(args.plot).suffix == "" else outputs.check(args.plot)
    uncertainty = _identified_box(cfg, args.box, args.widen)
    from ecu.progress import BatchProgress

    # A bar of the stages (stderr, a terminal only); Ctrl-C stops at once, nothing written.
    points = cfg.analysis.box.points
    stages = BatchProgress.for_command(args, "ecu analyze: robust box", points**4,
                                       unit="plants", stoppable=False)  # fmt: skip
    with stages:
        report = analyze(cfg, uncertainty, on_plant=stages)
        data = report.to_json()
        sampled = None
        if args.samples:
            from ecu.analysis.sampling import sample_study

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
        from ecu.control.split import torque_split_response

        stages.phase("ecu analyze: torque split", None)
        split = torque_split_response(cfg)
        data["torque_split"] = split.to_json()
        outputs.add_json(args.json, data)
        if args.plot:
            from ecu.analysis.plots import add_figures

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


def _identify(args: argparse.Namespace) -> int:
    from ecu.identify import IdentifyError, IdentifyOptions, identify, read_stroke_log
    from ecu.identify.export import nominal_toml

    cfg: Config = config_from(args)
    outputs = _calibration_outputs(args)

    from ecu.identify.strokelog import MAX_STROKES

    max_strokes = args.max_strokes or MAX_STROKES

    def read(path: str) -> StrokeData:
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
    from ecu.progress import BatchProgress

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
            outputs.add(args.toml, lambda p: _write_text(p, text))
    if args.plot:
        from ecu.identify.plots import figures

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


def _tune_q(args: argparse.Namespace) -> int:
    from ecu.tune.box import UncertaintyBox
    from ecu.tune.export import observer_toml
    from ecu.tune.report import tune

    cfg: Config = config_from(args)
    outputs = _calibration_outputs(args)
    nominal = cfg.nominal.dem()
    box = _identified_box(cfg, None, None)
    if box is None:
        box = UncertaintyBox.from_ranges(cfg.analysis.box, cfg.plant.dem())
    if box.base.cylinders != nominal.cylinders:
        raise ConfigError(
            f"nominal.cylinders = {nominal.cylinders} differs from plant.cylinders = "
            f"{box.base.cylinders}: the nominal model and the box must describe the same engine"
        )
    t = cfg.tune
    L = cfg.nominal.d + cfg.observer.transport_delay
    report = tune(
        nominal,
        box,
        loop_delay=L,
        order=t.order,
        margin=t.margin,
        frequencies=t.frequencies,
        box_points=t.box_points,
        max_gain=t.max_gain if t.max_gain > 0.0 else math.inf,
        max_sensitivity=t.max_sensitivity if t.max_sensitivity > 0.0 else math.inf,
        max_command_gain=t.max_command_gain if t.max_command_gain > 0.0 else math.inf,
    )
    outputs.add_json(args.json, report.to_json())
    if args.toml:
        text = observer_toml(report, nominal, cfg.observer.transport_delay)
        outputs.add(args.toml, lambda p: _write_text(p, text))
    if args.plot:
        from ecu.tune.plots import figures

        for name, fig in figures(report, nominal, box).items():
            outputs.add_figure(Path(args.plot) / f"{name}.png", fig)
    outputs.commit()
    pq = report.paper_q
    wc = report.worst_case
    ratio = report.bandwidth_ratio_to_paper
    print(
        f"Q = {_poly(report.q_num)} / {_poly(report.q_den)} (order {report.order}, loop delay "
        f"{L}): bandwidth {report.bandwidth:.4f} rad/stroke"
        + (f" ({ratio:.3f}× the paper's Q)" if ratio is not None else "")
    )
    limit = {
        "margin": "the margin binds",
        "max_gain": f"the noise bound sup|Q| ≤ {report.max_gain or 0.0:g} binds",
        "sensitivity": f"the bound M_s ≤ {report.max_sensitivity or 0.0:g} binds",
        "command_gain": f"the command-noise bound {report.max_command_gain or 0.0:g} binds",
        "plateau": "the DC-slope guard binds",
        "structure": "the order binds",
    }[report.binding]
    print(
        f"  certified sup|QΔ| ≤ {report.certified_max_abs_q_delta:.4f} (margin "
        f"{report.margin:g}; {limit}), largest at K={wc.K:.3g}, F={wc.F:.3g}, X={wc.X:.3g}, "
        f"eta={wc.eta:.3g}, ω = {wc.omega:.3f}; box "
        + ", ".join(f"{k} {v[0]:.4g}…{v[1]:.4g}" for k, v in report.box.items() if k != "source")
    )
    print(
        f"  paper's Q: bandwidth {pq.bandwidth:.4f}, certified sup|QΔ| ≤ "
        f"{pq.certified_max_abs_q_delta:.4f} ("
        + ("small gain holds" if pq.small_gain_certified else "small gain FAILS")
        + ")"
    )
    if not report.certified:
        print(
            f"ecu tune-q: no Q certified within the margin {report.margin:g}; "
            "this is the best found",
            file=sys.stderr,
        )
    return 0


def _calibration_outputs(args: argparse.Namespace) -> Outputs:
    """The outputs of ``identify`` and ``tune-q`` (JSON, optional TOML and figure
    directory), checked before any work is done."""
    outputs = Outputs()
    outputs.check(args.json)
    if args.toml:
        outputs.check(args.toml)
    if args.plot:
        outputs.directory(args.plot)
    return outputs


def _write_text(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8")


def _poly(c: list[float]) -> str:
    terms = [f"{x:+.5g}" + (f" z^-{i}" if i else "") for i, x in enumerate(c)]
    return "(" + " ".join(terms).lstrip("+") + ")"


def _run(args: argparse.Namespace) -> int:
    without_mdf_support(args.log)  # before python-can is imported: a faster node start
    import can

    from ecu.bus.codec import FrameCodec
    from ecu.bus.frames import EcuStatus, ThrottleAirCommand
    from ecu.bus.matrix import MappedCodec
    from ecu.node import EcuApplication, serve
    from ecu.node.bus import open_node_bus, refuse_in_process_bus, set_receive_buffer
    from ecu.node.keepalive import KeepAlive, keep_alive_json
    from ecu.node.process import (
        StopFlag,
        announce_ready,
        check_cpu,
        ecu_beacon,
        freeze_heap,
        setup_realtime,
    )
    from ecu.node.recorder import FrameRecorder
    from ecu.node.runner import Application

    if args.cpu is not None:
        check_cpu(args.cpu)  # bad input: exit 2 before anything starts
    cfg: Config = config_from(args)
    codec: FrameCodec | MappedCodec
    if args.dbc or args.mapping:
        from ecu.bus.matrix import load_matrix_mapping

        if not (args.dbc and args.mapping):
            raise ConfigError("--dbc and --mapping go together (the user's DBC and its mapping)")
        if cfg.bus.secoc.enabled:
            raise ConfigError(
                "bus.secoc.enabled with --dbc/--mapping: authenticated frames are defined for "
                "dbc/engine.dbc only (its SecOC attributes)"
            )
        codec = MappedCodec(args.dbc, load_matrix_mapping(args.mapping))
    else:
        codec = FrameCodec.for_bus(cfg.bus)  # bad keys: one line, before the bus opens
    refuse_in_process_bus(cfg, "ecu run", command_line=args.command_line)
    if args.monitor:
        from ecu.monitor import check_dashboard

        check_dashboard(args, "ecu run")
    app = EcuApplication(cfg, codec, keep_log=False)
    outputs = Outputs()
    if args.json:
        outputs.check(args.json)
    keep = None
    if args.keep_alive:
        outputs.check(args.keep_alive)  # its directory: bad input before the bus opens
        keep = KeepAlive(app, args.keep_alive)
    node: Application = keep if keep is not None else app
    # The start-up handshake: an EcuStatus every 0.1 s until the first crank event (for at
    # most the idle timeout: an ECU and a TCU waiting for a plant must not keep each other up).
    beacon = ecu_beacon(app, args.idle_timeout or None)
    recorder = FrameRecorder(args.log)  # a bad path fails here, before the bus opens
    stop = StopFlag(args.idle_timeout)
    try:
        bus = open_node_bus(cfg, announce=True)
    except BaseException:
        recorder.close(False)
        raise
    rcvbuf = set_receive_buffer(bus, cfg.ecu.receive_buffer_bytes)
    command_id = app.codec.frame_id(ThrottleAirCommand)
    # Real-time hygiene: pinned, prioritised, locked as far as permitted (else a warning),
    # and the start-up heap frozen so that the collections in slack time stay short.
    rt = setup_realtime(rt_priority=args.rt_priority, cpu=args.cpu, lock_memory=args.lock_memory)
    gc_in_slack = not args.no_gc_freeze
    if gc_in_slack:
        freeze_heap(rt)
    announce_ready()
    ok = False
    live = None
    if args.monitor:  # the dashboard hears every frame received and sent
        from ecu.monitor import monitored

        node, live = monitored(node, app.codec, "ecu run")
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

        stats = serve(
            bus,
            node,
            stop=done,
            measured_id=command_id,
            on_receive=seen,
            gc_in_slack=gc_in_slack,
            beacon=beacon,
            in_slack=keep.save if keep is not None else None,
        )
        ok = True
    finally:
        if live is not None:
            live.stop()
        bus.shutdown()
        if keep is not None:
            keep.save(force=True)  # an orderly stop keeps the last point
        recorder.close(ok)  # raises one line if the log could not be written
    report = app.report()
    if beacon is not None and beacon.sent:  # the announcements are frames sent too
        name = EcuStatus.NAME
        report.frames_sent[name] = report.frames_sent.get(name, 0) + beacon.sent
    report.latency = stats.latency_summary()
    report.send_errors = stats.send_errors
    report.stopped_by = stop.reason or "strokes"
    report.receive_buffer_bytes = rcvbuf
    rt.gc_collections = stats.gc_collections
    p999 = stats.latency.percentile(99.9)
    rt.latency_p999_us = None if p999 is None else p999 / 1e3
    more: dict[str, object] = {"realtime": rt.to_json()}
    more["units"] = {"latency": "µs", "counts": "strokes or frames", "air": "mg/stroke",
                     "torque": "N·m"}  # fmt: skip
    if keep is not None:
        more["keep_alive"] = keep_alive_json(keep) or {}
    outputs.add_json(args.json, {**report.to_json(), **more})
    outputs.commit()
    brief = {"strokes": report.strokes, "final_mode": report.final_mode}
    print(json.dumps({**brief, "latency": report.latency.to_json(), "realtime": rt.to_json()}))
    return 0


def analyze_preset() -> dict[str, Any]:
    """§4.3: H_u = 1, loop delay d, actual X 0.07, F 0.7, η 0.4 with K_act swept."""
    from ecu.config import PAPER_PRESET

    return {**PAPER_PRESET, "plant": {**PAPER_PRESET["plant"], "eta": 0.4}}


def __getattr__(name: str) -> Any:
    """``ANALYZE_PRESET`` (:func:`analyze_preset`), built when asked for: importing this
    module imports no configuration model (see :mod:`ecu.commandline`)."""
    if name == "ANALYZE_PRESET":
        return analyze_preset()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def build(parser: OneLineParser) -> None:
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    p = sub.add_parser("analyze", help="the paper's frequency-domain study (Fig. 4–6) and more")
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
    p.set_defaults(func=_analyze)

    p = sub.add_parser(
        "identify",
        help="the nominal DEM (X, F, K, η, d) fitted to stroke logs, with 95 %% intervals",
    )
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
    p.set_defaults(func=_identify)

    p = sub.add_parser(
        "tune-q",
        help="the fastest Q whose robust stability is certified over the uncertainty box",
    )
    add_common(p, json=False, plot=False)
    p.add_argument("--json", required=True, type=output_file, metavar="OUT.json",
                   help="write the results")  # fmt: skip
    p.add_argument("--toml", type=output_file, metavar="OUT.toml",
                   help="write [nominal] and [observer] for --config")  # fmt: skip
    p.add_argument("--plot", type=output_file, metavar="DIR", help="write the figure into DIR")
    p.set_defaults(func=_tune_q)

    p = sub.add_parser("run", help="the ECU node on a python-can bus (crank-event driven)")
    add_common(p, plot=False)
    p.add_argument("--strokes", type=positive_int, default=None, help="stop after N strokes")
    add_idle_timeout(p)
    p.add_argument(
        "--log", type=output_file, metavar="FILE", help="record every frame the ECU receives"
    )
    p.add_argument(
        "--keep-alive",
        type=output_file,
        metavar="FILE",
        help="keep the last operating point in FILE (saved every 50 strokes and at the stop, "
        "atomically) and start warm from it after a restart",
    )
    add_bus_options(p)
    p.add_argument("--dbc", type=input_file, metavar="FILE.dbc",
                   help="run on this CAN matrix (with --mapping)")  # fmt: skip
    p.add_argument(
        "--mapping",
        type=input_text,
        metavar="FILE.toml",
        help="which Message.Signal of --dbc carries torque, air, speed, request and command",
    )
    p.add_argument(
        "--monitor",
        action="store_true",
        help="show the live dashboard of hil monitor on the terminal while the node runs",
    )

    p.add_argument(
        "--rt-priority",
        type=whole_number(1, 99, "a SCHED_FIFO priority"),
        default=None,
        metavar="N",
        help="run under SCHED_FIFO at priority N (1…99; needs CAP_SYS_NICE, else a warning)",
    )
    p.add_argument(
        "--cpu",
        type=whole_number(0, 4095, "a CPU number"),
        default=None,
        metavar="N",
        help="pin the node to CPU N (e.g. one isolated with isolcpus)",
    )
    p.add_argument(
        "--lock-memory",
        action="store_true",
        help="mlockall the node's memory (needs CAP_IPC_LOCK or ulimit -l, else a warning)",
    )
    p.add_argument(
        "--no-gc-freeze",
        action="store_true",
        help="leave the garbage collector as Python runs it (default: gc.freeze() after "
        "start-up, no collection between a frame and its command, collections in slack time)",
    )
    p.set_defaults(func=_run)


def main(argv: Sequence[str] | None = None) -> int:
    return run("ecu", build, argv)


if __name__ == "__main__":
    sys.exit(main())
