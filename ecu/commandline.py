"""What the ``ecu`` and ``hil`` command lines share: options, errors, exit status.

Every command takes ``--config FILE.toml`` and repeated ``--set dotted.key=value``. Bad
input prints one line on stderr and exits with status 2; nothing half-written is left.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import logging
import math
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NoReturn, Protocol, cast

from ecu.cluster import check_workers as check_workers
from ecu.cluster import max_workers as max_workers
from ecu.errors import ConfigError, EcuDobError
from ecu.interrupt import STOP_SIGNALS, Interrupted, raise_interrupted
from ecu.io import same_file_key
from ecu.limits import MAX_STROKES

# This module and the two command lines import nothing heavy (no numpy, pydantic, the
# configuration models) when they are imported: :func:`run` installs the stop signals'
# handlers first, so a Ctrl-C during the imports of the command that follow is one line
# too. (``check_workers`` and ``max_workers`` are the options' checks of --workers.)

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


def whole_number(lo: int, hi: int, what: str = "a whole number") -> Callable[[str], int]:
    """argparse type: a whole number ``lo`` … ``hi`` (``what`` names it in the error)."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"expected {what} {lo} … {hi}, got {n}")
        return n

    return parse


count = whole_number(0, 100_000)
"""argparse type: a count of refits, replicates … (0 … 100 000)."""

seed = whole_number(0, 2**63 - 1, "a seed")
"""argparse type: the seed of a random generator (numpy takes no negative one)."""


def _number(text: str, ok: Callable[[float], bool], expected: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(x) and ok(x)):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return x


def finite_float(text: str) -> float:
    """argparse type: a finite number (not NaN or infinite)."""
    return _number(text, lambda x: True, "a finite number")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (a rate, a duration, a factor)."""
    return _number(text, lambda x: x > 0.0, "a finite number > 0")


def non_negative_float(text: str) -> float:
    """argparse type: a finite number ≥ 0 (a tolerance, a resolution; 0 often: none)."""
    return _number(text, lambda x: x >= 0.0, "a finite number >= 0")


# -- the files a command reads and writes ----------------------------------------------------
# Options name their role by their argparse type; :func:`run` checks them all together
# before the command starts: inputs that are files must be regular files, and no output
# may be another output or an input under a second name.


def input_file(text: str) -> str:
    """argparse type of a file the command reads and seeks in (a log, a DBC, a JSON): it
    must be a regular file (checked by :func:`check_paths`, after parsing)."""
    return text


def input_text(text: str) -> str:
    """argparse type of a text input read once in whole (a TOML configuration, a mapping
    or a preset name): a pipe does, e.g. ``--config <(…)``."""
    return text


def output_file(text: str) -> str:
    """argparse type of a file or directory the command writes."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an output path is empty")
    return text


def _label(action: argparse.Action) -> str:
    return (
        action.option_strings[-1] if action.option_strings else str(action.metavar or action.dest)
    )


def _chosen_actions(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> list[argparse.Action]:
    """The actions of ``parser`` and of the sub-command chosen in ``args``."""
    out: list[argparse.Action] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            chosen = action.choices.get(getattr(args, action.dest, None) or "")
            if chosen is not None:
                out += _chosen_actions(chosen, args)
        else:
            out.append(action)
    return out


def check_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse, in one line, an input file that is not a regular file, two outputs that are
    one file (relative paths, symbolic and hard links resolved), and an output that is
    an input file: before the command does any work, so nothing is lost."""
    inputs: dict[object, str] = {}
    outputs: dict[object, str] = {}
    for action in _chosen_actions(parser, args):
        value = getattr(args, action.dest, None)
        if value is None or action.type not in (input_file, input_text, output_file):
            continue
        for path in value if isinstance(value, list) else [value]:
            label = f"{_label(action)} {path!r}"
            if action.type is input_file:
                if not os.path.exists(path):
                    raise ConfigError(f"{label} does not exist")
                if os.path.isdir(path):
                    raise ConfigError(f"{label} is a directory, not a file")
                if not os.path.isfile(path):
                    raise ConfigError(
                        f"{label} is not a regular file (a pipe or a device): give a file"
                    )
            if action.type is output_file:
                key = same_file_key(path)
                if key in inputs:
                    raise ConfigError(f"{label} is the input {inputs[key]}: give another file")
                if key in outputs and outputs[key] != label:
                    raise ConfigError(f"{label} and {outputs[key]} are the same file: "
                                      "give each output its own")  # fmt: skip
                outputs[key] = label
            elif os.path.exists(path):  # (a preset name is not a file)
                key = same_file_key(path)
                if key in outputs:
                    raise ConfigError(f"{outputs[key]} is the input {label}: give another file")
                inputs.setdefault(key, label)


def add_overrides(p: argparse.ArgumentParser, what: str = "a configuration key") -> None:
    """``--set KEY=VALUE`` (repeatable) into ``args.overrides``."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override {what}, e.g. --set nominal.K=0.5 (repeatable)",
    )


def add_common(p: argparse.ArgumentParser, *, json: bool = True, plot: bool = True) -> None:
    """``--config``, ``--set`` and, where the command writes them, ``--json``/``--plot``."""
    p.add_argument(
        "--config", type=input_text, metavar="FILE.toml", help="configuration file (TOML)"
    )
    add_overrides(p)
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective configuration as TOML (every key) and exit",
    )
    if json:
        p.add_argument("--json", type=output_file, metavar="PATH", help="write the results as JSON")
    if plot:
        p.add_argument(
            "--plot",
            type=output_file,
            metavar="PATH",
            help="write the figure(s); the format from the suffix",
        )


def add_idle_timeout(p: argparse.ArgumentParser) -> None:
    """``--idle-timeout S`` of a node: it stops after S s of a quiet bus (after its first
    frame); 60 s by default, 0 never."""
    p.add_argument(
        "--idle-timeout",
        type=non_negative_float,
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
    bit_rate = whole_number(1, 100_000_000, "a bit rate, bit/s,")
    g.add_argument("-b", "--bitrate", type=bit_rate, help="bit rate, bit/s")
    g.add_argument("--fd", action="store_true", default=None, help="CAN FD")
    g.add_argument("--data-bitrate", type=bit_rate, help="CAN FD data bit rate, bit/s")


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


class Command(Protocol):
    """A sub-command's module (cantools' ``subparsers/`` layout): its line of help, its
    options, and what it does (the exit status)."""

    HELP: str

    def add_arguments(self, p: argparse.ArgumentParser) -> None: ...

    def run(self, args: argparse.Namespace) -> int: ...


def add_commands(
    parser: argparse.ArgumentParser, commands: Mapping[str, str], only: str | None = None
) -> None:
    """The sub-commands ``name → module`` (each a :class:`Command`). With ``only`` just that
    module is imported; the others get an empty parser, so that the usage still lists them."""
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    for name, module in commands.items():
        if only is not None and name != only:
            sub.add_parser(name)
            continue
        command = cast(Command, importlib.import_module(module))
        p = sub.add_parser(name, help=command.HELP)
        command.add_arguments(p)
        p.set_defaults(func=command.run)


def chosen_command(words: Sequence[str], commands: Mapping[str, str]) -> str | None:
    """The sub-command ``words`` (the arguments after the program) name: the first that is
    not an option, if it is one of ``commands`` (else None: all of them are built)."""
    for word in words:
        if word == "--" or word.startswith("-"):
            continue
        return word if word in commands else None
    return None


def dispatch(
    prog: str,
    commands: Mapping[str, str],
    argv: Sequence[str] | None,
    *,
    reads_mdf: Sequence[str] = (),
) -> int:
    """:func:`run` the command line of ``prog`` importing only the chosen command's module.

    A process of its own (``argv`` None) does without python-can's MF4 support
    (:func:`without_mdf_support`) unless a ``.mf4`` file is named or the command is one of
    ``reads_mdf`` (which read recordings of any name)."""
    words = sys.argv[1:] if argv is None else list(argv)
    name = chosen_command(words, commands)
    if argv is None and name not in reads_mdf:
        without_mdf_support(*words)
    return run(prog, functools.partial(add_commands, commands=commands, only=name), argv)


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

    The stop signals' handlers come first, before the parser and the command import
    anything: SIGINT, SIGTERM and SIGHUP at any moment unwind the command (its outputs are
    not written, its temporary files are removed) with one line and the status 128 + the
    signal's number. (A node's own :class:`~ecu.node.process.StopFlag` turns them into an
    orderly stop instead, with its report written.) An error of the system (a full disk, a
    failing device) is one line and status 2 too.
    """
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, raise_interrupted) for sig in STOP_SIGNALS}
    try:
        return _dispatch(prog, build, argv)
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
    except OSError as exc:  # what the system refused (ENOSPC, EIO …): no traceback
        name = f" {str(exc.filename)!r}" if exc.filename else ""
        print(f"{prog}: error: {exc.strerror or exc}{name}: stopped", file=sys.stderr)
        return EXIT_USAGE
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _dispatch(prog: str, build: Callable[[OneLineParser], None], argv: Sequence[str] | None) -> int:
    parser = make_parser(prog, build)
    args = parser.parse_args(argv)
    args.command_line = argv is None  # a process of its own (not called from Python)
    level = logging.WARNING - 10 * (args.verbose - args.quiet)
    logging.basicConfig(level=max(logging.DEBUG, min(logging.CRITICAL, level)), stream=sys.stderr,
                        format=f"{prog}: %(levelname)s: %(message)s")  # fmt: skip
    warnings.showwarning = _one_line_warning
    check_paths(parser, args)
    status: int = args.func(args)
    return status
