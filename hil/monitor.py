"""``hil monitor``: a live terminal view of a running bus, reading it like any listener.

The dashboard itself — :class:`~ecu.monitor.BusMonitor` (a python-can listener that keeps,
in fixed memory, torque against request, the air command, the disturbance estimate, the
mode and fault flags, frame rates, latency percentiles and late commands) and
:func:`~ecu.monitor.render` — lives in :mod:`ecu.monitor`, where ``ecu run --monitor`` and
``hil bench --monitor`` use it too. ``hil monitor`` refreshes it a few times a second from
a live bus (``-i socketcan -c vcan0``, next to ``candump``) or plays a recorded log
through it.
"""

from __future__ import annotations

import math
import time

import can

from ecu.errors import ConfigError
from ecu.monitor import HISTORY, BusMonitor, LiveDashboard, MonitorState, play, render, show

__all__ = [
    "HISTORY",
    "BusMonitor",
    "LiveDashboard",
    "MonitorState",
    "play",
    "render",
    "show",
    "watch",
]


def watch(
    bus: can.BusABC,
    mon: BusMonitor,
    *,
    refresh_hz: float = 4.0,
    duration_s: float | None = None,
) -> None:
    """Read ``bus`` until ``duration_s`` (finite, > 0) passes or Ctrl-C, refreshing the
    view ``refresh_hz`` times a second."""
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ConfigError(f"the duration must be a finite number > 0 s, got {duration_s}")
    t_end = None if duration_s is None else time.monotonic() + duration_s
    with LiveDashboard(mon, refresh_hz=refresh_hz) as live:
        while t_end is None or time.monotonic() < t_end:
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                mon.on_message_received(msg)
            live.tick()
