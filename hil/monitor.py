"""``hil monitor``: a live terminal view of a running bus, reading it like any listener.

:class:`BusMonitor` is a python-can listener: it decodes every frame of ``dbc/engine.dbc``
it hears and keeps, in fixed memory, what an engineer watches on a bench — torque against
request, the air command, the disturbance estimate, the mode and fault flags from
``EcuStatus``, frame rates, the command latency seen on the bus (from the frame that closes
stroke k to the command for k+1) and the commands that came too late (after the next
crank event). :func:`render` draws that as a rich panel; ``hil monitor`` refreshes it a few
times a second from a live bus (``-i socketcan -c vcan0``, next to ``candump``) or plays a
recorded log through it.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import can
from rich.console import Group, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import (
    EcuStatus,
    EngineAir,
    EngineTorque,
    ThrottleAirCommand,
    TorqueRequest,
)
from ecu.control import Mode
from ecu.node.latency import LatencyHistogram
from ecu.supervision import FaultFlag, unwrap

HISTORY = 120
"""Strokes of torque and request kept for the trace (a ring buffer)."""

_SPARK = "▁▂▃▄▅▆▇█"


@dataclass
class MonitorState:
    """What the monitor has seen (fixed memory: ring buffers and counters)."""

    frames: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    stroke: int | None = None
    torque: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY))
    request: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY))
    requests: dict[int, float] = field(default_factory=dict)
    air: float | None = None
    rpm: float | None = None
    command: float | None = None
    disturbance: float | None = None
    mode: str = "—"
    modes: Counter[str] = field(default_factory=Counter)
    flags: Counter[str] = field(default_factory=Counter)
    latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    late_commands: int = 0
    first_t: float | None = None
    last_t: float | None = None
    _closed: dict[int, float] = field(default_factory=dict)
    _rate_t: dict[str, deque[float]] = field(default_factory=dict)


class BusMonitor(can.Listener):
    """A python-can listener that keeps a :class:`MonitorState`.

    Parameters
    ----------
    codec : FrameCodec, optional
        The CAN matrix (default ``dbc/engine.dbc``).
    """

    def __init__(self, codec: FrameCodec | None = None) -> None:
        self.codec = codec or FrameCodec()
        self.state = MonitorState()

    def on_message_received(self, msg: can.Message) -> None:
        """One frame heard on the bus (its timestamp is the bus's clock)."""
        s = self.state
        frame = self.codec.decode(msg)
        name = frame.name or f"0x{frame.arbitration_id:x}"
        s.frames[name] += 1
        t = msg.timestamp
        if math.isfinite(t):
            s.first_t = t if s.first_t is None else s.first_t
            s.last_t = t
            s._rate_t.setdefault(name, deque(maxlen=64)).append(t)
        if not frame.ok:
            if frame.name:
                s.rejected[frame.status.value] += 1
            return
        v = frame.value
        if isinstance(v, EngineTorque):
            k = v.stroke if s.stroke is None else unwrap(v.stroke, s.stroke)
            s.stroke = k
            s.torque.append(v.torque_nm)
            s.request.append(s.requests.pop(k, s.request[-1] if s.request else math.nan))
            for old in [j for j in s.requests if j < k - 64]:
                del s.requests[old]
            s._closed[k] = t
            for j in [j for j in s._closed if j < k - 1]:  # commands that never came
                del s._closed[j]
        elif isinstance(v, EngineAir):
            s.air, s.rpm = v.air_mg, v.rpm
        elif isinstance(v, TorqueRequest):
            ref = s.stroke if s.stroke is not None else v.target_stroke
            s.requests[unwrap(v.target_stroke, ref)] = v.torque_nm
        elif isinstance(v, ThrottleAirCommand):
            s.command = v.air_mg
            if s.stroke is not None:
                target = unwrap(v.target_stroke, s.stroke)
                closed = s._closed.pop(target - 1, None)
                if closed is not None and math.isfinite(t):
                    s.latency.add(max(0, int((t - closed) * 1e9)))
                if target <= s.stroke:
                    s.late_commands += 1  # the segment it was for has already run
        elif isinstance(v, EcuStatus):
            s.disturbance = v.disturbance_mg
            s.mode = Mode(v.mode).name if v.mode in Mode._value2member_map_ else str(v.mode)
            s.modes[s.mode] += 1
            for flag in FaultFlag:
                if flag and flag.name and v.fault_flags & flag:
                    s.flags[flag.name.lower()] += 1

    def rate_hz(self, name: str) -> float | None:
        """Frames per second of ``name`` over its last 64 frames."""
        ts = self.state._rate_t.get(name)
        if not ts or len(ts) < 2 or ts[-1] <= ts[0]:
            return None
        return (len(ts) - 1) / (ts[-1] - ts[0])


def _sparkline(values: list[float], lo: float, hi: float, width: int = 60) -> str:
    vals = values[-width:]
    if not vals or hi <= lo:
        return ""
    out = []
    for v in vals:
        if not math.isfinite(v):
            out.append(" ")
            continue
        i = int((min(max(v, lo), hi) - lo) / (hi - lo) * (len(_SPARK) - 1))
        out.append(_SPARK[i])
    return "".join(out)


def _num(x: float | None, fmt: str = ".1f", unit: str = "") -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:{fmt}}{unit}"


def render(mon: BusMonitor, title: str = "") -> RenderableType:
    """The dashboard of what ``mon`` has seen."""
    s = mon.state
    torque, request = list(s.torque), list(s.request)
    finite = [v for v in torque + request if math.isfinite(v)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    err = [a - b for a, b in zip(torque, request, strict=True) if math.isfinite(a - b)]
    rms = math.sqrt(sum(e * e for e in err) / len(err)) if err else None

    head = Table.grid(padding=(0, 2))
    for _ in range(4):
        head.add_column()
    head.add_row(
        f"stroke [b]{_num(s.stroke, 'd')}[/]",
        f"mode [b]{s.mode}[/]",
        f"speed {_num(s.rpm, '.0f', ' rpm')}",
        f"torque {_num(torque[-1] if torque else None, '.1f', ' N·m')}",
    )
    head.add_row(
        f"request {_num(request[-1] if request else None, '.1f', ' N·m')}",
        f"air {_num(s.air, '.1f', ' mg')}",
        f"command {_num(s.command, '.1f', ' mg')}",
        f"disturbance d̂ {_num(s.disturbance, '+.1f', ' mg')}",
    )
    trace = Text()
    trace.append(f"torque  [{lo:.0f} … {hi:.0f} N·m] ", style="bold")
    trace.append(_sparkline(torque, lo, hi) + "\n", style="cyan")
    trace.append(f"request [{lo:.0f} … {hi:.0f} N·m] ", style="bold")
    trace.append(_sparkline(request, lo, hi), style="magenta")
    trace.append(
        f"\nrms(torque − request) over the last {len(err)} strokes: {_num(rms, '.2f')} N·m"
    )

    rates = Table("frame", "received", "rate [1/s]", title="frames", expand=False)
    for name, n in sorted(s.frames.items()):
        rates.add_row(name, str(n), _num(mon.rate_hz(name), ".0f"))
    health = Table("health", "count", title="faults and timing", expand=False)
    lat = s.latency
    p50, p99 = lat.percentile(50), lat.percentile(99)
    health.add_row("command latency p50 / p99 [µs]", f"{_num(p50 and p50 / 1e3, '.0f')} / "
                   f"{_num(p99 and p99 / 1e3, '.0f')}")  # fmt: skip
    health.add_row("late commands (deadline misses)", str(s.late_commands))
    for status, n in sorted(s.rejected.items()):
        health.add_row(f"rejected: {status}", str(n))
    for flag, n in sorted(s.flags.items()):
        health.add_row(f"flag: {flag} (strokes)", str(n))
    for mode, n in sorted(s.modes.items()):
        health.add_row(f"mode {mode} (strokes)", str(n))
    span = (s.last_t - s.first_t) if s.first_t is not None and s.last_t is not None else 0.0
    return Panel(
        Group(head, trace, rates, health),
        title=f"ecu-dob monitor {title}".strip(),
        subtitle=f"{sum(s.frames.values())} frames over {span:.2f} s",
    )


def play(mon: BusMonitor, msgs: list[can.Message]) -> None:
    """Feed a recorded stream to the monitor."""
    for m in msgs:
        mon.on_message_received(m)


def watch(
    bus: can.BusABC,
    mon: BusMonitor,
    *,
    refresh_hz: float = 4.0,
    duration_s: float | None = None,
) -> None:
    """Read ``bus`` until ``duration_s`` passes or Ctrl-C, refreshing the view."""
    from rich.live import Live

    t_end = None if duration_s is None else time.monotonic() + duration_s
    with Live(render(mon), refresh_per_second=refresh_hz, screen=False) as live:
        t_next = 0.0
        while t_end is None or time.monotonic() < t_end:
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                mon.on_message_received(msg)
            now = time.monotonic()
            if now >= t_next:
                live.update(render(mon))
                t_next = now + 1.0 / refresh_hz
