"""``hil bench``: the plant, the TCU and the ECU on one bus (in process on python-can's
virtual bus, else three processes)."""

from __future__ import annotations

import argparse
import contextlib
import sys
from typing import Any

from ecu.commandline import add_bus_options, add_common, output_file, positive_int
from ecu.errors import ConfigError
from ecu.progress import BatchProgress, mark_partial
from hil.bench import run_bench, runs_in_process
from hil.commands.common import add_fault_options, checked_outputs, commit, config_from, faults

HELP = "plant, TCU and ECU on one bus"


def add_arguments(p: argparse.ArgumentParser) -> None:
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
    add_fault_options(p)
    p.add_argument(
        "--monitor",
        action="store_true",
        help="show the live dashboard of hil monitor while the in-process bench runs "
        "(a terminal only)",
    )


def run(args: argparse.Namespace) -> int:
    cfg = config_from(args)
    specs = faults(args)
    in_process = runs_in_process(cfg)
    if args.monitor:
        from ecu.monitor import BusMonitor, LiveDashboard, check_dashboard  # rich: tui extra

        check_dashboard(args, "hil bench")
        if not in_process:
            raise ConfigError(
                "hil bench --monitor runs with the in-process bench (bus.interface = virtual); "
                "on a real bus watch it with hil monitor -i … -c … beside the bench"
            )
    outputs = checked_outputs(args, args.log)
    # The in-process bench reports its strokes and stops at the next one on a signal; the
    # three processes stop as before (their children with them), without a bar.
    progress = BatchProgress.for_command(args, "hil bench", args.strokes, stoppable=in_process)
    progress.enabled = progress.enabled and in_process
    hooks: dict[str, Any] = {}
    dashboard: Any = contextlib.nullcontext()
    if in_process:
        hooks = {"on_stroke": progress, "on_phase": progress.phase}
        if args.monitor:
            progress.enabled = False  # the dashboard shows the stroke
            mon = BusMonitor()
            dashboard = LiveDashboard(mon, refresh_hz=4.0, title="hil bench")
            progress.ticks.append(dashboard.tick)
            hooks["listener"] = mon.on_message_received
    with progress, dashboard:
        bench = run_bench(cfg, args.strokes, args.log, faults=specs, seed=args.seed, **hooks)
    m = bench.report
    data = mark_partial(m.to_json(), progress, args.strokes)
    commit(args, outputs, data, "plot_bench", bench, note=progress.note(m.strokes, args.strokes))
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
