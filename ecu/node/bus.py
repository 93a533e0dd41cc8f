"""Building a python-can bus from configuration: ``can.Bus(**bus_config)``."""

from __future__ import annotations

import contextlib
import socket
import sys
from typing import Any

import can

from ecu.config import Config
from ecu.errors import ConfigError
from ecu.node.localbus import INTERFACE as LOCAL_INTERFACE

_NO_BITRATE = ("virtual", LOCAL_INTERFACE, "socketcan", "udp_multicast")
"""Interfaces without a bit rate to set (python-can refuses or ignores it)."""

IN_PROCESS: tuple[str, ...] = ("virtual", LOCAL_INTERFACE)
"""The interfaces whose buses exist only inside one process."""


def resolve_bus(cfg: Config, **extra: Any) -> tuple[dict[str, Any], str]:
    """The keyword arguments of ``can.Bus`` and where they came from.

    The configuration (``--config``, ``--set bus.*``, ``-i``/``-c``/``-b``) wins; when it
    names neither interface nor channel, python-can's own configuration (config file,
    environment: :func:`can.util.load_config`) is used, and only without that the defaults
    (the in-process ``virtual`` bus).
    """
    b = cfg.bus
    given = b.model_fields_set
    source = "configuration"
    interface: Any = b.interface
    channel: Any = b.channel
    bitrate: Any = b.bitrate
    if not ({"interface", "channel"} & given):
        try:
            pc = dict(can.util.load_config())
        except (can.CanError, ValueError, KeyError, OSError):
            pc = {}
        if pc.get("interface"):
            interface = pc["interface"]
            channel = pc.get("channel", channel)
            if "bitrate" in pc and "bitrate" not in given:
                bitrate = pc["bitrate"]
            source = "python-can configuration (config file or CAN_* environment)"
        else:
            source = "defaults"
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel, **b.options, **extra}
    if interface not in _NO_BITRATE:
        kwargs.setdefault("bitrate", bitrate)
        if b.fd:
            kwargs.setdefault("fd", True)
            if b.data_bitrate is not None:
                kwargs.setdefault("data_bitrate", b.data_bitrate)
    elif b.fd:
        kwargs.setdefault("fd", True)
    return kwargs, source


def describe_bus(kwargs: dict[str, Any], source: str) -> str:
    """One line for the start of a node: which bus it opens, and why."""
    shown = ", ".join(f"{k}={v!r}" for k, v in kwargs.items())
    return f"bus: {shown} (from the {source})"


def open_node_bus(cfg: Config, *, announce: bool = False, **extra: Any) -> can.BusABC:
    """Open the configured bus; a failure is a one-line :class:`ConfigError`. With
    ``announce`` the resolved bus is printed on stderr first."""
    kwargs, source = resolve_bus(cfg, **extra)
    if announce:
        print(describe_bus(kwargs, source), file=sys.stderr, flush=True)
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise ConfigError(
            f"cannot open bus interface={kwargs['interface']!r} channel={kwargs['channel']!r}: "
            f"{exc}"
        ) from None


def refuse_in_process_bus(cfg: Config, node: str, *, command_line: bool) -> None:
    """A node started from the command line on python-can's ``virtual`` bus can never meet
    its partners (that bus lives inside one process): say so at once."""
    kwargs, _ = resolve_bus(cfg)
    if command_line and kwargs["interface"] in IN_PROCESS:
        raise ConfigError(
            f"{node} on the in-process {kwargs['interface']!r} bus would wait for partners "
            "that cannot come "
            "(it exists only inside one process): give -i/-c (e.g. -i socketcan -c vcan0), "
            "bus.interface, or python-can's configuration; `hil bench` runs all nodes in one "
            "process on 'virtual'"
        )


def set_receive_buffer(bus: can.BusABC, size: int) -> int | None:
    """Ask for a socket receive buffer of ``size`` bytes; return what the kernel granted.

    Only socket buses have one: SocketCAN, and python-can's ``udp_multicast`` (its UDP
    socket); None otherwise. The kernel accounts each queued CAN frame at its buffer's
    true size (~ 1 kB), not 16 bytes, so the default 212 kB
    (``net.core.rmem_max``) holds a couple of hundred frames. As root ``SO_RCVBUFFORCE``
    lifts that cap; otherwise ``SO_RCVBUF`` is clamped to ``rmem_max``. ``getsockopt``
    reports the doubled value the kernel uses for bookkeeping.
    """
    sock = getattr(bus, "socket", None)
    if sock is None:  # udp_multicast keeps its socket one level down
        sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is None or not hasattr(sock, "setsockopt"):
        return None
    force = getattr(socket, "SO_RCVBUFFORCE", 33)
    try:
        sock.setsockopt(socket.SOL_SOCKET, force, size)
    except OSError:  # not privileged: the capped request
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    try:
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return None
