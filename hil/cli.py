"""The ``hil`` command: the world around the ECU — simulation, experiments, the plant and
TCU nodes, the bench, and replay of recorded logs."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ecu.commandline import (
    OneLineParser,
    add_bus_options,
    add_common,
    add_idle_timeout,
    check_workers,
    count,
    input_file,
    input_text,
    max_workers,
    non_negative_float,
    output_file,
    positive_float,
    positive_int,
    run,
    seed,
    without_mdf_support,
)
from ecu.commandline import config_from as _config_from
from ecu.errors import ConfigError
from ecu.io import Outputs, write_json

if TYPE_CHECKING:
    from hil.config import HilConfig
    from hil.faults import FaultSpec


def config_from(args: argparse.Namespace) -> HilConfig:
    """The whole configuration (the ECU's and the world's sections) of the command line."""
    from hil.config import HilConfig

    return _config_from(args, model=HilConfig)


def _outputs(args: argparse.Namespace, *more: str | None) -> Outputs:
    """The command's output files, their directories checked before any work is done."""
    outputs = Outputs()
    for path in (getattr(args, "json", None), getattr(args, "plot", None), *more):
        if path:
            outputs.check(path)
    return outputs


def _commit(
    args: argparse.Namespace,
    outputs: Outputs,
    data: Any,
    figure: str,
    *fig_args: Any,
    **fig_kwargs: Any,
) -> None:
    """Queue the JSON and, with --plot, the figure ``hil.plots.<figure>(...)``; write them
    all or none. (matplotlib is imported only when a plot is asked for.)"""
    outputs.add_json(args.json, data)
    if args.plot:
        from hil import plots

        outputs.add_figure(args.plot, getattr(plots, figure)(*fig_args, **fig_kwargs))
    outputs.commit()


def _throttle_step(args: argparse.Namespace, cfg: HilConfig) -> int:
    from hil.experiments import throttle_step

    if not 0 < cfg.scenario.start_stroke < args.strokes - 100:
        raise ConfigError(
            f"scenario.start_stroke = {cfg.scenario.start_stroke} must leave 100 strokes "
            f"after the step within --strokes {args.strokes}"
        )
    outputs = _outputs(args)
    result = throttle_step(cfg, args.strokes)
    m = result.report
    _commit(args, outputs, m.to_json(), "plot_throttle_step", result)
    print(
        f"throttle step on {m.plant} at stroke {m.step_at}: air {m.air_before_mg:.1f} → "
        f"{m.air_after_mg:.1f} mg, torque {m.torque_before:.1f} → {m.torque_after:.1f} "
        f"N·m (nominal {m.nominal_torque_after:.1f}); 90 % rise in {m.rise_strokes_90} "
        f"strokes (nominal {m.nominal_rise_strokes_90}); actual − nominal rms "
        f"{m.rms_nominal_error:.2f}, peak {m.peak_nominal_error:+.2f} N·m at stroke "
        f"{m.peak_nominal_error_stroke}"
    )
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from ecu.progress import BatchProgress, mark_partial
    from hil.simulate import simulate

    cfg = config_from(args)
    if cfg.scenario.kind == "throttle-step":
        return _throttle_step(args, cfg)
    outputs = _outputs(args)
    runs = 2 + cfg.spark.enabled  # with observer, feed-forward only (, air path only)
    with BatchProgress.for_command(args, "hil simulate", runs * args.strokes) as progress:
        result = simulate(cfg, args.strokes, on_stroke=progress)
    m = result.report
    data = mark_partial(m.to_json(), progress, args.strokes)
    note = progress.note(m.strokes, args.strokes)
    _commit(args, outputs, data, "plot_simulation", result, note=note)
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


def _monitor(args: argparse.Namespace) -> int:
    from rich.console import Console

    from hil.monitor import BusMonitor, play, render, watch

    mon = BusMonitor()
    if args.log:
        from hil.replay import read_log

        play(mon, read_log(args.log))
        Console().print(render(mon, Path(args.log).name))
        return 0
    from ecu.node.bus import open_node_bus, refuse_in_process_bus

    cfg = config_from(args)
    refuse_in_process_bus(cfg, "hil monitor", command_line=args.command_line)
    bus = open_node_bus(cfg, announce=True)
    try:
        watch(bus, mon, refresh_hz=args.refresh, duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    Console().print(render(mon))
    return 0


def _faults(args: argparse.Namespace) -> list[FaultSpec]:
    """The ``--fault`` specifications of the command line (checked before anything runs)."""
    from hil.faults import parse_faults

    return parse_faults(getattr(args, "fault", None) or [])


def _add_fault_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault: KIND:FRAME:RATE (random) or KIND:FRAME@START+LENGTH (strokes); "
        "kinds drop duplicate delay=N reorder corrupt-crc freeze-counter skip-counter "
        "out-of-range silence flood babble spoof plant-restart ecu-restart tcu-silent "
        "(repeatable)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the random faults (default 0)")


def _node_setup(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from ecu.node.bus import open_node_bus, refuse_in_process_bus
    from hil.bench import check_bench_config
    from hil.scenarios import reference_profile

    cfg = config_from(args)
    check_bench_config(cfg)
    refuse_in_process_bus(cfg, f"hil {args.command}", command_line=args.command_line)
    reference = reference_profile(cfg.scenario, args.strokes)
    return cfg, reference, open_node_bus(cfg, announce=True)


def _plant(args: argparse.Namespace) -> int:
    without_mdf_support()  # before python-can is imported: a faster node start
    import numpy as np

    from ecu.bus.codec import FrameCodec
    from ecu.model import stroke_period_s
    from ecu.node.bus import resolve_bus
    from ecu.node.process import StopFlag, announce_ready
    from hil.nodes import PlantApplication
    from hil.nodes.runners import Handshake, PaceCounts, run_plant, wait_for_partners
    from hil.simulate import make_plant

    faults = _faults(args)
    if not 0.0 < args.start_timeout <= 3600.0:  # also NaN
        raise ConfigError(f"--start-timeout {args.start_timeout:g}: expected 0 < S ≤ 3600 s")
    cfg, reference, bus = _node_setup(args)
    stop = StopFlag()
    plant = make_plant(cfg)
    u0 = plant.steady_air_for_torque(float(reference[0]))
    plant.reset_steady(u0)
    app = PlantApplication(plant, u0, FrameCodec.for_bus(cfg.bus), cfg.faults)
    injector = None
    if faults:
        from hil.faults import FaultInjector

        lead = cfg.tcu.lead_strokes + cfg.preview_horizon
        injector = FaultInjector(faults, FrameCodec(), seed=args.seed, lead=lead)
    handshake = None
    if not args.no_handshake:  # wait for the ECU and the TCU to announce themselves
        handshake = Handshake(
            args.start_timeout,
            cfg.tcu.lead_strokes + cfg.preview_horizon,
            cfg.preview_horizon,
            restarts=tuple(f.end for f in faults if f.kind == "ecu-restart" and f.rate is None),
            bus="{interface}:{channel}".format(**resolve_bus(cfg)[0]),
        )
    pace = PaceCounts()
    announce_ready()
    waited = None
    try:
        if handshake is not None:
            waited = wait_for_partners(bus, app, handshake, stop=lambda: stop.signalled)
        elapsed = run_plant(
            bus,
            app,
            args.strokes,
            pacing=cfg.plant.pacing,
            period_s=stroke_period_s(cfg.plant.rpm, cfg.plant.cylinders),
            command_timeout_s=cfg.plant.command_timeout_ms / 1000.0,
            stop=lambda: stop.signalled,
            injector=injector,
            handshake=handshake,
            counts=pace,
        )
    finally:
        bus.shutdown()
    report = app.report()
    report.elapsed_s = elapsed
    if handshake is not None:
        report.handshake_s = waited
        if cfg.plant.pacing == "lockstep":
            report.tcu_waits, report.tcu_late = pace.tcu_waits, pace.tcu_late
            report.ecu_restarts_awaited = pace.ecu_restarts
    if injector is not None:
        report.faults_by_injector = dict(injector.injected)
    if args.torque_out:
        from ecu.io import write_with

        write_with(args.torque_out, lambda p: np.save(p, np.asarray(app.torque)))
    if args.json:
        write_json(args.json, report.to_json())
    return 0


def _tcu(args: argparse.Namespace) -> int:
    without_mdf_support()
    import can

    from ecu.bus.codec import FrameCodec
    from ecu.node import serve
    from ecu.node.process import StopFlag, announce_ready
    from ecu.node.runner import NodeStats, send_all
    from hil.nodes import TcuApplication

    faults = _faults(args)
    cfg, reference, bus = _node_setup(args)
    codec = FrameCodec.for_bus(cfg.bus)  # with bus.secoc: signs its requests
    app = TcuApplication(reference, cfg.preview_horizon, cfg.tcu.lead_strokes, codec)
    if faults:
        from hil.faults import FaultInjector, InjectingBus
        from hil.nodes.runners import TcuWithFaults

        injector = FaultInjector(faults, FrameCodec(), seed=args.seed)
        bus = InjectingBus(bus, injector, lambda: app.events)
        node: Any = TcuWithFaults(app, bus)  # the injector's own frames once per event
    else:
        node = app
    stop = StopFlag(args.idle_timeout)
    stats = NodeStats()
    try:
        send_all(bus, app.prefill().frames, stats)
        announce_ready()

        def seen(msg: can.Message) -> None:
            stop.received()

        stats = serve(
            bus,
            node,
            stop=lambda: stop.signalled or stop.idle() or app.events >= args.strokes,
            on_receive=seen,
        )
    finally:
        bus.shutdown()
    if args.json:
        report = app.report()
        report.send_errors = stats.send_errors
        if faults:
            report.faults_injected = dict(injector.injected)
        write_json(args.json, report.to_json())
    return 0


def _bench(args: argparse.Namespace) -> int:
    import contextlib

    from ecu.progress import BatchProgress, mark_partial
    from hil.bench import run_bench, runs_in_process

    cfg = config_from(args)
    faults = _faults(args)
    in_process = runs_in_process(cfg)
    if args.monitor:
        from ecu.monitor import check_dashboard

        check_dashboard(args, "hil bench")
        if not in_process:
            raise ConfigError(
                "hil bench --monitor runs with the in-process bench (bus.interface = virtual); "
                "on a real bus watch it with hil monitor -i … -c … beside the bench"
            )
    outputs = _outputs(args, args.log)
    # The in-process bench reports its strokes and stops at the next one on a signal; the
    # three processes stop as before (their children with them), without a bar.
    progress = BatchProgress.for_command(args, "hil bench", args.strokes, stoppable=in_process)
    progress.enabled = progress.enabled and in_process
    hooks: dict[str, Any] = {}
    dashboard: Any = contextlib.nullcontext()
    if in_process:
        hooks = {"on_stroke": progress, "on_phase": progress.phase}
        if args.monitor:
            from ecu.monitor import BusMonitor, LiveDashboard

            progress.enabled = False  # the dashboard shows the stroke
            mon = BusMonitor()
            dashboard = LiveDashboard(mon, refresh_hz=4.0, title="hil bench")
            progress.ticks.append(dashboard.tick)
            hooks["listener"] = mon.on_message_received
    with progress, dashboard:
        run = run_bench(cfg, args.strokes, args.log, faults=faults, seed=args.seed, **hooks)
    m = run.report
    data = mark_partial(m.to_json(), progress, args.strokes)
    _commit(args, outputs, data, "plot_bench", run, note=progress.note(m.strokes, args.strokes))
    lat = m.latency

    def num(x: float | None, fmt: str = ".0f") -> str:
        return "n/a" if x is None else format(x, fmt)

    print(
        f"{m.scenario} on {m.interface} ({m.pacing}): {m.strokes} strokes, "
        f"{num(m.strokes_per_s)} strokes/s, processes {m.processes}"
        + ("" if m.startup_s is None else f" (start-up {m.startup_s:.1f} s)")
    )
    print(
        f"  rms error {m.rms_error:.3f} with observer, "
        f"{num(m.rms_error_feedforward_only, '.3f')} feed-forward only (offline); "
        f"bench − simulate max {num(m.max_deviation_from_simulate, '.4f')} "
        f"(bound {num(m.deviation_bound, '.4f')}"
        + ("" if m.deviation_bound_valid else ", which holds only for an undisturbed linear loop")
        + ")"
    )
    if m.rms_error_air_only is not None:
        print(
            f"  torque split: peak {m.peak_error:.3f}; air path only rms "
            f"{m.rms_error_air_only:.3f}, peak {num(m.peak_error_air_only, '.3f')} (offline); "
            f"fuel penalty {num(m.fuel_penalty_percent, '.2f')} % of the work, "
            f"{m.spark_limited_strokes} strokes at spark.efficiency_min"
        )
    print(
        f"  latency p50 {num(lat.p50_us)} µs, p99 {num(lat.p99_us)} µs, "
        f"max {num(lat.max_us)} µs; deadline misses {m.deadline_misses}; "
        f"modes {m.modes}; final {m.final_mode}"
    )
    if not any(m.modes.values()):
        print(
            "hil bench: the ECU never commanded (no stroke had a valid engine torque): "
            "the figures are the open-loop plant's, not a result",
            file=sys.stderr,
        )
        return progress.status("hil bench", m.strokes, args.strokes) or 1
    return progress.status("hil bench", m.strokes, args.strokes)


def _replay(args: argparse.Namespace) -> int:
    from hil import replay as rp

    cfg = config_from(args)
    # What each way of replaying writes; a flag that cannot apply is refused, not ignored.
    writes = {"to_bus": (), "golden": ("json",), "takeover": ("json",)}
    modes = [m for m in writes if getattr(args, m) not in (None, False)]
    if len(modes) > 1:
        raise ConfigError(" and ".join(_flag(m) for m in modes) + " exclude each other")
    if not modes:
        return _observe(args, cfg)
    mode = modes[0]
    for f in ("series", "plot", "json", "intervention", "spark_efficiency"):
        if getattr(args, f) and f not in writes[mode]:
            raise ConfigError(f"{_flag(f)} cannot apply with {_flag(mode)}")
    if Path(args.log).suffix.lower() == ".parquet":
        raise ConfigError(
            f"{_flag(mode)} needs a CAN log; a stroke log (.parquet) is replayed through the "
            "observer (or written as a CAN log by hil import --out FILE.blf)"
        )
    msgs = rp.read_log(args.log)
    if args.to_bus:
        from ecu.node.bus import open_node_bus

        bus = open_node_bus(cfg, announce=True)
        try:
            n = rp.replay_to_bus(bus, msgs, timing=args.timing, rpm=cfg.plant.rpm, speed=args.speed)
        finally:
            bus.shutdown()
        print(
            f"replayed {n} frames onto {cfg.bus.interface}:{cfg.bus.channel} "
            f"({args.timing} timing, speed ×{args.speed:g})"
        )
        return 0
    if args.golden:
        produced = rp.ecu_on_log(cfg, msgs)
        golden_path = Path(args.golden)
        if args.update_golden:
            write_json(golden_path, {"log": Path(args.log).name, **produced.to_json()})
            print(f"golden outputs written to {golden_path} ({len(produced.target)} strokes)")
            return 0
        if not golden_path.is_file():
            raise rp.ReplayError(
                f"golden file {str(golden_path)!r} does not exist (create it with --update-golden)"
            )
        golden = rp.load_golden(golden_path)
        try:
            report = rp.compare_golden(produced, golden, args.tolerance)
        except rp.GoldenMismatchError as exc:
            print(f"hil replay: {exc}", file=sys.stderr)
            return 1
        if args.json:
            write_json(args.json, report.to_json())
        print(
            f"outputs match {golden_path} ({len(produced.target)} strokes, "
            f"max |Δair| {report.max_diff_air_command:.3g} mg)"
        )
        return 0
    result = rp.takeover(cfg, msgs, args.takeover, args.strokes)
    if args.json:
        write_json(args.json, result.to_json())
    print(
        f"plant takes over at stroke {result.takeover_stroke}: torque step "
        f"{result.torque_step_at_takeover:+.3f} N·m, final mode {result.final_mode}"
    )
    return 0


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _observe(args: argparse.Namespace, cfg: HilConfig) -> int:
    from ecu.progress import BatchProgress, mark_partial, progress_only
    from hil import replay as rp

    outputs = _outputs(args, args.series)
    with BatchProgress.for_command(args, "hil replay: reading", None, unit="frames") as progress:
        progress.defer = False  # reading the file: Ctrl-C stops at once (nothing to report)
        series = rp.read_series(args.log, cfg, on_frame=progress, on_phase=progress.phase)
        decoded_all = not progress.stopped
        progress.phase("hil replay: observer", int(series.k.size), "strokes")
        observed = rp.observe_log(
            cfg,
            series,
            spark_efficiency=args.spark_efficiency,
            # stopped while decoding: the observer covers the strokes decoded
            on_stroke=progress_only(progress) if progress.stopped else progress,
        )
    m = observed.report
    if args.intervention:
        m.intervention, observed.intervention_mg = rp.intervention(
            cfg, observed, args.intervention, args.intervention_scale
        )
    if args.series:
        outputs.add(args.series, lambda p: rp.write_series(p, observed))
    requested = int(series.k.size) if decoded_all else None  # unknown: the log was not read
    data = mark_partial(m.to_json(), progress, requested)
    note = progress.note(m.strokes, requested)
    title = Path(args.log).name
    _commit(args, outputs, data, "plot_replay", observed, title=title, note=note, cfg=cfg)
    rms = "n/a" if m.rms_disturbance_mg is None else f"{m.rms_disturbance_mg:.2f}"
    peak = "n/a" if m.max_disturbance_mg is None else f"{m.max_disturbance_mg:.2f}"
    print(
        f"{Path(args.log).name}: {m.strokes} strokes ({m.segments} segments, "
        f"{m.strokes_invalid} invalid), {m.frames_rejected} frames rejected; "
        f"disturbance rms {rms} mg, max {peak} mg"
    )
    se = m.spark_efficiency
    if se is not None:
        w = se.rms_disturbance_mg_without
        without = "n/a" if w is None else f"{w:.2f}"
        print(
            f"  torque divided by the spark efficiency {se.channel} (mean "
            f"{se.mean_efficiency or 0:.3f}, {se.strokes_retarded} strokes retarded, "
            f"{se.strokes_unknown} unknown): disturbance rms {rms} mg, {without} mg without"
        )
    iv = m.intervention
    if iv is not None:
        corr = "n/a" if iv.correlation is None else f"{iv.correlation:.3f}"
        print(
            f"  against the intervention −({iv.channel}·{iv.scale_nm:g} − torque) / "
            f"{iv.torque_per_air_nm_per_mg:.3f} N·m/mg: correlation {corr}, rms "
            f"{iv.rms_disturbance_mg or 0:.1f} mg (estimate) vs "
            f"{iv.rms_intervention_mg or 0:.1f} mg (intervention), {iv.strokes_used} strokes"
        )
    return progress.status("hil replay", m.strokes, requested)


def _import(args: argparse.Namespace) -> int:
    from hil.recording import detect_format, import_recording, load_mapping

    config_from(args)  # the other keys of --config/--set are checked, though not used here
    out = Path(args.out)
    outputs = _outputs(args, args.out)
    suffix = out.suffix.lower()
    from ecu.io import writable_log_suffixes

    if suffix != ".parquet" and suffix not in writable_log_suffixes():
        raise ConfigError(
            f"--out {str(out)!r}: a stroke log is .parquet or a CAN log "
            f"({', '.join(writable_log_suffixes())})"
        )
    mapping_name = args.mapping
    if mapping_name is None:
        fmt = detect_format(args.log)
        if fmt not in ("me7logger", "can"):
            raise ConfigError(
                f"{args.log!r} is a {fmt} file: give --mapping FILE.toml naming its channels "
                "(docs/how-to/own-logs.md)"
            )
        mapping_name = "me7logger" if fmt == "me7logger" else "ecu-dob"
    mapping = load_mapping(mapping_name, args.overrides)
    from ecu.progress import BatchProgress

    name = Path(args.log).name
    # a stroke log without a figure is streamed: bounded memory, the same file byte for byte
    streamed = suffix == ".parquet" and not args.plot
    with BatchProgress.for_command(args, f"hil import {name}", None, stoppable=False) as bar:
        if streamed:
            from hil.recording.importer import import_committed

            summary = import_committed(
                outputs, out, args.json, args.log, mapping, args.dbc, on_stroke=bar
            )
        else:
            log, summary = import_recording(args.log, mapping, dbc=args.dbc)
    warnings = list(summary.warnings)
    if streamed:
        pass  # written and committed
    elif suffix == ".parquet":
        outputs.add(out, lambda p: log.write_parquet(p))
    else:
        from hil.recording.canlog import write_strokelog_can

        def write_can(p: Path) -> None:
            warnings.extend(write_strokelog_can(log, p).warnings())

        outputs.add(out, write_can)
    data = summary.to_json()
    data["warnings"] = warnings
    outputs.add_json(None if streamed else args.json, data)
    if args.plot:
        from hil import plots

        outputs.add_figure(args.plot, plots.plot_import(log, Path(args.log).name))
    outputs.commit()
    rate = summary.stroke_rate_hz
    print(
        f"{Path(args.log).name} ({summary.source_format}): {summary.strokes} strokes in "
        f"{summary.segments} segments, {summary.strokes_invalid} invalid, "
        f"{summary.duration_s:.1f} s at {summary.sample_rate_hz:.0f} Hz; strokes/s median "
        f"{rate.median:.0f} ({rate.min:.0f}–{rate.max:.0f}); rpm {summary.rpm_min:.0f}–"
        f"{summary.rpm_max:.0f}; {summary.cylinders} cylinders → {out}"
    )
    for w in warnings:
        print(f"  warning: {w}", file=sys.stderr)
    return 0


def _fleet_progress(base: Any, total: int, args: argparse.Namespace) -> Any:
    """The fleet's progress (``hil.fleet.Progress``) drawn as the shared bar of
    :mod:`ecu.progress` (stderr, a terminal only, not with -q)."""
    from ecu.progress import BatchProgress

    class Bar(base):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__(total)
            self.enabled = False  # its own line: replaced by the shared bar
            self.bar = BatchProgress.for_command(args, "hil fleet", total, unit="logs",
                                                 stoppable=False)  # fmt: skip
            self.bar.__enter__()

        def update(self, row: Any) -> None:
            super().update(row)
            self.bar(self.done)

        def close(self) -> None:
            self.bar.redraw()
            self.bar.close()

    return Bar()


def _fleet(args: argparse.Namespace) -> int:
    from hil.fleet import Progress, expand_logs, load_settings, run_fleet
    from hil.fleet.summary import summarise
    from hil.fleet.table import write_table

    out = Path(args.out)
    if out.suffix.lower() != ".parquet":
        raise ConfigError(f"--out {str(out)!r}: the fleet table is .parquet")
    if args.workers is not None:
        check_workers(args.workers)
    if args.scheduler is not None and args.workers is not None:
        raise ConfigError("--workers applies to the local cluster; it excludes --scheduler")
    outputs = Outputs()
    for path in (args.out, args.json):
        if path:
            outputs.check(path)
    # --plot names a directory, made when the outputs are committed (not on a failure)
    plot_dir = outputs.directory(args.plot) if args.plot else None
    settings = load_settings(
        args.config or (),
        args.overrides,
        compare=args.compare,
        mapping=args.mapping,
        identify=args.identify,
        chunk_strokes=args.chunk_strokes,
        bootstrap=args.bootstrap,
        split_strokes=args.split_strokes,
    )
    refs = expand_logs(args.logs)
    run = run_fleet(
        refs,
        settings,
        scheduler=args.scheduler,
        workers=args.workers,
        progress=_fleet_progress(Progress, len(refs), args),
    )
    summary = summarise(run)
    compare, identify = settings.compare is not None, settings.identify
    outputs.add(out, lambda p: write_table(p, run.rows, compare=compare, identify=identify))
    outputs.add_json(args.json, summary.to_json())
    if plot_dir is not None:
        from hil.fleet.plots import fleet_figures

        for name, fig in fleet_figures(run.rows, summary).items():
            outputs.add_figure(plot_dir / name, fig)
    outputs.commit()
    print(
        f"{summary.logs} logs ({summary.logs_failed} failed), {summary.strokes} strokes, "
        f"{summary.duration_s:.0f} s of engine time in {summary.wall_s:.1f} s on "
        f"{run.scheduler} ({run.workers} workers): {summary.logs_per_s:.2f} logs/s, "
        f"{summary.strokes_per_s:.0f} strokes/s → {out}"
    )
    for w in summary.worst[:3]:
        peak = "n/a" if w.max_disturbance_mg is None else f"{w.max_disturbance_mg:.1f}"
        at = "" if w.max_disturbance_t_s is None else f" at {w.max_disturbance_t_s:.2f} s"
        print(f"  worst: {w.file}: max |d̂| {peak} mg{at}")
    if summary.compare is not None:
        c = summary.compare
        worse = ", ".join(f"{k} on {v}" for k, v in c.worse.items() if v) or "on none"
        print(f"  --compare {c.config}: worse {worse} of {c.logs} logs")
    for e in summary.errors:
        print(f"  failed: {e.file}: {e.error}", file=sys.stderr)
    return 0


def build(parser: OneLineParser) -> None:
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    p = sub.add_parser("simulate", help="closed loop without a bus, with and without the observer")
    add_common(p)
    p.add_argument(
        "--strokes", type=positive_int, default=1200, help="strokes to run (default 1200)"
    )
    p.set_defaults(func=_simulate)

    p = sub.add_parser("bench", help="plant, TCU and ECU on one bus")
    add_common(p)
    p.add_argument(
        "--strokes", type=positive_int, default=1200, help="strokes to run (default 1200)"
    )
    p.add_argument(
        "--log",
        type=output_file,
        metavar="FILE",
        help="record every frame (.blf, .asc, .log, .csv, .trc)",
    )
    add_bus_options(p)
    _add_fault_options(p)
    p.add_argument(
        "--monitor",
        action="store_true",
        help="show the live dashboard of hil monitor while the in-process bench runs "
        "(a terminal only)",
    )
    p.set_defaults(func=_bench)

    p = sub.add_parser(
        "replay",
        help="a recorded log through the observer, onto a bus, "
        "against golden outputs, or handed over to the plant model",
    )
    add_common(p)
    p.add_argument(
        "log",
        type=input_file,
        metavar="LOG",
        help="python-can log (.blf .asc .log .csv .trc .mf4 …) or a stroke log (.parquet)",
    )
    p.add_argument(
        "--series",
        type=output_file,
        metavar="FILE",
        help="write one row per stroke (.parquet or .csv): k, t_s, segment, valid, rpm, "
        "air_mg, torque_nm, equivalent_input_mg, disturbance_mg and the extra channels",
    )
    p.add_argument(
        "--intervention",
        metavar="CHANNEL",
        help="compare the estimate with basic − actual torque, CHANNEL the log's basic torque "
        "(ME7: mibas_w); the JSON gets 'intervention'",
    )
    p.add_argument(
        "--intervention-scale",
        type=positive_float,
        default=1.0,
        metavar="NM",
        help="N·m per unit of --intervention (ME7's %%: MDNORM/100, e.g. 6)",
    )
    p.add_argument(
        "--spark-efficiency",
        metavar="CHANNEL",
        help="divide the torque by this spark efficiency before the observer, as the ECU's "
        "torque split does: a channel of the log or NUM/DEN of two (ME7: mifa_w/mibas_w, "
        "with mifa_w among the import mapping's extra channels); the JSON gets "
        "'spark_efficiency'",
    )
    p.add_argument("--to-bus", action="store_true", help="send the log's input frames onto bus.*")
    add_bus_options(p)
    p.add_argument(
        "--timing",
        choices=["original", "stroke"],
        default="original",
        help="with --to-bus: recorded gaps, or one crank event per stroke at plant.rpm",
    )
    p.add_argument("--speed", type=positive_float, default=1.0,
                   help="with --to-bus: time divided by this")  # fmt: skip
    p.add_argument("--golden", type=input_text, metavar="FILE.json",
                   help="compare the ECU's outputs to these")  # fmt: skip
    p.add_argument("--update-golden", action="store_true", help="write --golden instead")
    p.add_argument(
        "--tolerance",
        type=non_negative_float,
        default=1e-6,
        metavar="MG",
        help="largest accepted difference of air command and estimate, mg",
    )
    p.add_argument(
        "--takeover",
        type=positive_int,
        metavar="N",
        help="replay up to stroke N, then the plant model runs on under the ECU",
    )
    p.add_argument(
        "--strokes",
        type=positive_int,
        default=200,
        help="with --takeover: strokes to run after N (default 200)",
    )
    p.set_defaults(func=_replay)

    p = sub.add_parser(
        "import",
        help="a time-based recording (logger CSV, any CSV, MDF 4, a CAN log) onto crank events",
    )
    add_common(p)
    p.add_argument("log", type=input_file, metavar="LOG", help="the recording")
    p.add_argument(
        "--out",
        required=True,
        type=output_file,
        metavar="STROKELOG",
        help="the stroke log: .parquet, or a CAN log suffix (frames of dbc/engine.dbc)",
    )
    p.add_argument(
        "--mapping",
        type=input_text,
        metavar="FILE|PRESET",
        help="channel mapping (TOML) or a preset (me7logger, ecu-dob); detected for ME7Logger "
        "CSV and our own CAN logs; --set mapping.<key>=… overrides it",
    )
    p.add_argument("--dbc", type=input_file, metavar="FILE.dbc", help="the DBC of a CAN log")
    p.set_defaults(func=_import)

    p = sub.add_parser(
        "fleet",
        help="import, replay (compare, identify) every log of a fleet on Dask: one row per log",
    )
    p.add_argument(
        "logs",
        type=input_text,
        metavar="LOGS",
        nargs="+",
        help="log files, directories (searched recursively) or globs; fsspec URLs too",
    )
    p.add_argument(
        "--config",
        type=input_text,
        metavar="FILE.toml",
        action="append",
        help="configuration (repeatable: a log takes the first whose nominal.cylinders is its "
        "engine's, then the default)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a configuration (or mapping.*) key, e.g. --set nominal.K=0.5",
    )
    p.add_argument(
        "--out", required=True, type=output_file, metavar="TABLE.parquet",
        help="the table, one row per log",
    )  # fmt: skip
    p.add_argument("--json", type=output_file, metavar="SUMMARY", help="write the summary")
    p.add_argument("--plot", type=output_file, metavar="DIR", help="write the figures into DIR")
    p.add_argument(
        "--mapping",
        type=input_text,
        metavar="FILE|PRESET",
        help="channel mapping of time-based recordings (ME7Logger CSV: preset me7logger)",
    )
    p.add_argument(
        "--compare",
        type=input_text,
        metavar="FILE.toml",
        help="replay again with FILE.toml on top of the configuration; per-log differences",
    )
    p.add_argument("--identify", action="store_true", help="fit the DEM to each log (ecu.identify)")
    p.add_argument(
        "--bootstrap",
        type=count,
        default=0,
        metavar="N",
        help="with --identify: bootstrap replicates per log (default 0: Jacobian intervals)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler (tcp://host:8786); default a local cluster",
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the local cluster (default the CPU count; 0: serial; at "
        f"most 4 per CPU and 64: {max_workers()} here)",
    )
    p.add_argument(
        "--chunk-strokes",
        type=positive_int,
        default=16_384,
        metavar="N",
        help="strokes per chunk of the streaming replay (memory per worker)",
    )
    p.add_argument(
        "--split-strokes",
        type=positive_int,
        default=None,
        metavar="N",
        help="replay a stroke log (.parquet) of more strokes in ranges of at least N strokes, "
        "a task each, cut where the observer restarts after a gap (not with --identify)",
    )
    p.set_defaults(func=_fleet)

    p = sub.add_parser("monitor", help="a live terminal view of a bus (or of a recorded log)")
    add_common(p, json=False, plot=False)
    add_bus_options(p)
    p.add_argument("--log", type=input_file, metavar="FILE",
                   help="play a recorded log instead of a live bus")  # fmt: skip
    p.add_argument("--refresh", type=positive_float, default=4.0, metavar="HZ",
                   help="redraws per second")  # fmt: skip
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="stop after S s")  # fmt: skip
    p.set_defaults(func=_monitor)

    p = sub.add_parser("plant", help="the plant node on a python-can bus")
    add_common(p, plot=False)
    p.add_argument("--strokes", type=positive_int, default=1200)
    p.add_argument("--torque-out", type=output_file, metavar="FILE.npy",
                   help="write the plant torque series")  # fmt: skip
    p.add_argument(
        "--start-timeout",
        type=positive_float,
        default=60.0,
        metavar="S",
        help="wait at most S s for the ECU and the TCU to announce themselves (default 60)",
    )
    p.add_argument(
        "--no-handshake",
        action="store_true",
        help="start at once, without waiting for the ECU and the TCU (and without pacing the "
        "TCU in lockstep)",
    )
    add_bus_options(p)
    _add_fault_options(p)
    p.set_defaults(func=_plant)

    p = sub.add_parser("tcu", help="the TCU node on a python-can bus")
    add_common(p, plot=False)
    p.add_argument("--strokes", type=positive_int, default=1200)
    add_idle_timeout(p)
    add_bus_options(p)
    _add_fault_options(p)
    p.set_defaults(func=_tcu)


def main(argv: Sequence[str] | None = None) -> int:
    return run("hil", build, argv)


if __name__ == "__main__":
    sys.exit(main())
