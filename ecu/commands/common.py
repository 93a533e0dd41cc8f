"""What the commands share: the configuration of the command line (``hil``'s too) and the
outputs of the calibration commands (``identify``, ``tune-q``)."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar, overload

from ecu.commandline import PrintedConfig
from ecu.config import Config, dump_toml, load_config
from ecu.extras import require
from ecu.io import Outputs

C = TypeVar("C", bound=Config)


@overload
def config_from(args: argparse.Namespace, preset: Mapping[str, Any] | None = None) -> Config: ...


@overload
def config_from(
    args: argparse.Namespace, preset: Mapping[str, Any] | None = None, *, model: type[C]
) -> C: ...


def config_from(
    args: argparse.Namespace,
    preset: Mapping[str, Any] | None = None,
    model: type[Config] = Config,
) -> Config:
    """Load the configuration named on the command line as ``model`` (default
    :class:`~ecu.config.Config`; ``-i/-c/-b`` last); with ``--print-config`` print it as
    TOML and stop."""
    overrides = [*args.overrides, *_bus_overrides(args)]
    cfg = load_config(args.config, overrides, preset=preset, model=model)
    if getattr(args, "print_config", False):
        print(dump_toml(cfg, defaults=type(cfg)()), end="")
        raise PrintedConfig
    return cfg


def _bus_overrides(args: argparse.Namespace) -> list[str]:
    """``-i``, ``-c``, ``-b``, ``--fd``, ``--data-bitrate`` as ``bus.*`` settings."""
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


def calibration_outputs(args: argparse.Namespace) -> Outputs:
    """The outputs of ``identify`` and ``tune-q`` (JSON, optional TOML and figure
    directory), checked before any work is done (and, for figures, the plots extra)."""
    outputs = Outputs()
    outputs.check(args.json)
    if args.toml:
        outputs.check(args.toml)
    if args.plot:
        require("matplotlib", "plots", "a figure (--plot)")
        outputs.directory(args.plot)
    return outputs


def write_text(path: Path, text: str) -> None:
    """Write ``text`` as UTF-8 (an :meth:`~ecu.io.Outputs.add` writer)."""
    path.write_text(text, encoding="utf-8")
