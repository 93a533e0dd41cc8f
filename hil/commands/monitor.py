"""``hil monitor``: a live terminal view of a bus, or of a recorded log played through it."""

from __future__ import annotations

import argparse
from pathlib import Path

from ecu.commandline import add_bus_options, add_common, input_file, positive_float
from ecu.node.bus import open_node_bus, refuse_in_process_bus
from hil.commands.common import config_from
from hil.replay import read_log

HELP = "a live terminal view of a bus (or of a recorded log)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common(p, json=False, plot=False)
    add_bus_options(p)
    p.add_argument("--log", type=input_file, metavar="FILE",
                   help="play a recorded log instead of a live bus")  # fmt: skip
    p.add_argument("--refresh", type=positive_float, default=4.0, metavar="HZ",
                   help="redraws per second")  # fmt: skip
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="stop after S s")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from hil.monitor import BusMonitor, play, show, watch  # rich: the tui extra

    mon = BusMonitor()
    if args.log:
        play(mon, read_log(args.log))
        show(mon, Path(args.log).name)
        return 0
    cfg = config_from(args)
    refuse_in_process_bus(cfg, "hil monitor", command_line=args.command_line)
    bus = open_node_bus(cfg, announce=True)
    try:
        watch(bus, mon, refresh_hz=args.refresh, duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    show(mon)
    return 0
