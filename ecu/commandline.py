"""What the ``ecu`` and ``hil`` command lines share: options, errors, exit status.

Every command takes ``--config FILE.toml`` and repeated ``--set dotted.key=value``. Bad
input prints one line on stderr and exits with status 2; nothing half-written is left.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Mapping, Sequence
from types import FrameType
from typing import Any, NoReturn, TypeVar

from ecu.config import MAX_STROKES, Config, dump_toml, load_config
from ecu.errors import EcuDobError

EXIT_USAGE = 2


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and status 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def positive_int(text: str) -> int:
    """argparse type: a positive whole number (of strokes)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {n}")
    if n > MAX_STROKES:
        raise argparse.ArgumentTypeError(
            f"{n} is more than {MAX_STROKES:.0e} strokes (55 h at 1500 rpm): split the run"
        )
    return n


def add_common(p: argparse.ArgumentParser, *, json: bool = True, plot: bool = True) -> None:
    """``--config``, ``--set`` and, where the command writes them, ``--json``/``--plot``."""
    p.add_argument("--config", metavar="FILE.toml", help="configuration file (TOML)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a configuration key, e.g. --set nominal.K=0.5 (repeatable)",
    )
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective configuration as TOML (every key) and exit",
    )
    if json:
        p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    if plot:
        p.add_argument(
            "--plot", metavar="PATH", help="write the figure(s); the format from the suffix"
        )


def add_idle_timeout(p: argparse.ArgumentParser) -> None:
    """``--idle-timeout S`` of a node: it stops after S s of a quiet bus (after its first
    frame); 60 s by default, 0 never."""
    p.add_argument(
        "--idle-timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="stop after S s of a quiet bus, after its first frame (default 60; 0: never)",
    )


def add_bus_options(p: argparse.ArgumentParser) -> None:
    """python-can's own flags (``can.logger``, ``can.player`` and can-utils have them too);
    they override ``bus.*`` of the configuration."""
    g = p.add_argument_group("bus (python-can)")
    g.add_argument("-i", "--interface", help="python-can interface, e.g. socketcan, vector")
    g.add_argument("-c", "--channel", help="channel, e.g. vcan0, can0, 0 (Vector, PCAN …)")
    g.add_argument("-b", "--bitrate", type=int, help="bit rate, bit/s")
    g.add_argument("--fd", action="store_true", default=None, help="CAN FD")
    g.add_argument("--data-bitrate", type=int, help="CAN FD data bit rate, bit/s")


def _bus_overrides(args: argparse.Namespace) -> list[str]:
    out = []
    if getattr(args, "interface", None):
        out.append(f"bus.interface={_toml_str(args.interface)}")
    channel = getattr(args, "channel", None)
    if channel:
        out.append(f"bus.channel={channel if channel.isdigit() else _toml_str(channel)}")
    for key in ("bitrate", "data_bitrate"):
        if getattr(args, key, None) is not None:
            out.append(f"bus.{key}={int(getattr(args, key))}")
    if getattr(args, "fd", None):
        out.append("bus.fd=true")
    return out


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def without_mdf_support(*outputs: str | None) -> None:
    """Let python-can do without its MF4 support in this process.

    python-can imports asammdf (and with it pandas) when it is imported, for its ``.mf4``
    reader and writer: 0.3 s of every node's start on a PC, many seconds in the emulated
    test VM. A node that writes no ``.mf4`` log does not need it; call this before ``can``
    is first imported (afterwards it does nothing).
    """
    if "can" in sys.modules or "asammdf" in sys.modules:
        return
    if any(o is not None and str(o).lower().endswith(".mf4") for o in outputs):
        return
    sys.modules["asammdf"] = None  # type: ignore[assignment]  # import asammdf → ImportError


C = TypeVar("C", bound=Config)


def config_from(
    args: argparse.Namespace,
    preset: Mapping[str, Any] | None = None,
    model: type[C] = Config,  # type: ignore[assignment]
) -> C:
    """Load the configuration named on the command line as ``model`` (``-i/-c/-b`` last);
    with ``--print-config`` print it as TOML and stop."""
    overrides = [*args.overrides, *_bus_overrides(args)]
    cfg = load_config(args.config, overrides, preset=preset, model=model)
    if getattr(args, "print_config", False):
        print(dump_toml(cfg, defaults=type(cfg)()), end="")
        raise PrintedConfig
    return cfg


class PrintedConfig(Exception):  # noqa: N818 (a stop, not an error)
    """``--print-config`` printed the configuration: the command stops with status 0."""


def _one_line_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    print(f"warning: {message}", file=sys.stderr)


def version() -> str:
    """The installed package's version."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _version

    try:
        return _version("ecu-dob")
    except PackageNotFoundError:
        return "unknown"


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""The signals that stop a command the way Ctrl-C does (an orderly stop, nothing left)."""


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived (SIGINT, SIGTERM or SIGHUP): unwinds like Ctrl-C, so every
    ``finally`` runs — temporary files are removed and child processes are stopped."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signum)


def make_parser(prog: str, build: Callable[[OneLineParser], None]) -> OneLineParser:
    """The command line of ``prog``: ``--version``, ``-v``/``-q`` and ``build``'s
    sub-commands."""
    parser = OneLineParser(prog=prog)
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log (stderr)")
    parser.add_argument("-q", "--quiet", action="count", default=0, help="less log (stderr)")
    build(parser)
    return parser


def run(
    prog: str,
    build: Callable[[OneLineParser], None],
    argv: Sequence[str] | None,
) -> int:
    """Parse ``argv``, dispatch to the chosen sub-command, map errors to status 2.

    SIGTERM and SIGHUP are handled as SIGINT: the command unwinds, its outputs are not
    written, its temporary files are removed; the status is 128 + the signal's number.
    (A node's own :class:`~ecu.node.process.StopFlag` turns them into an orderly stop
    instead, with its report written.)
    """
    args = make_parser(prog, build).parse_args(argv)
    args.command_line = argv is None  # a process of its own (not called from Python)
    level = logging.WARNING - 10 * (args.verbose - args.quiet)
    logging.basicConfig(level=max(logging.DEBUG, min(logging.CRITICAL, level)), stream=sys.stderr,
                        format=f"{prog}: %(levelname)s: %(message)s")  # fmt: skip
    warnings.showwarning = _one_line_warning
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, _raise_interrupted) for sig in STOP_SIGNALS}
    try:
        status: int = args.func(args)
    except PrintedConfig:
        return 0
    except EcuDobError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Interrupted as exc:
        print(f"{prog}: stopped by {signal.Signals(exc.signum).name}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        return 128 + signal.SIGINT
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status
