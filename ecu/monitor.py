"""The live dashboard of a bus: a python-can listener that keeps what an engineer watches,
and its rich rendering — shared by ``hil monitor``, ``hil bench --monitor`` and
``ecu run --monitor``.

:class:`BusMonitor` is a python-can listener: it decodes every frame of ``dbc/engine.dbc``
it hears and keeps, in fixed memory, torque against request, the air command, the
disturbance estimate, the mode and fault flags from ``EcuStatus``, frame rates, the command
latency seen on the bus (from the frame that closes stroke k to the command for k+1) and
the commands that came too late (after the next crank event). :func:`render` draws that as
a rich panel; :class:`LiveDashboard` redraws it a few times a second from the caller's own
loop (no thread of its own: the listener's state is only touched by one thread).
"""

from __future__ import annotations

import math
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import IO, Any

import can

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import (
    EcuStatus,
    EngineAir,
    EngineTorque,
    ThrottleAirCommand,
    TorqueRequest,
)
from ecu.control import Mode
from ecu.errors import ConfigError
from ecu.extras import require
from ecu.node.latency import LatencyHistogram
from ecu.progress import terminal
from ecu.supervision import FaultFlag, unwrap

require("rich", "tui", "the live dashboard (hil monitor, --monitor)")  # one line if missing
from rich.console import Console, Group, RenderableType  # noqa: E402
from rich.live import Live  # noqa: E402
from rich.panel import Panel  # noqa: E402
from rich.table import Table  # noqa: E402
from rich.text import Text  # noqa: E402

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


def show(mon: BusMonitor, title: str = "") -> None:
    """Print the dashboard once on stdout (the last view of ``hil monitor``)."""
    Console().print(render(mon, title))


def check_dashboard(args: Any, command: str) -> None:
    """Refuse ``--monitor`` where it cannot be drawn: stdout not a terminal, or ``-q``."""
    if getattr(args, "quiet", 0) > 0:
        raise ConfigError(f"{command} --monitor draws on the terminal: it excludes -q")
    if not terminal(sys.stdout):
        raise ConfigError(
            f"{command} --monitor needs a terminal on stdout (use hil monitor --log FILE "
            "on a recorded log instead)"
        )


class LiveDashboard:
    """:func:`render` of a :class:`BusMonitor` on a terminal, redrawn at most ``refresh_hz``
    times a second when :meth:`tick` is called (from the loop that feeds the monitor).

    Use as a context manager; the last frame stays on the screen when it ends.

    Parameters
    ----------
    mon : BusMonitor
        The listener whose state is drawn.
    refresh_hz : float
        Redraws per second, 1/s (finite, > 0: else a one-line ConfigError).
    title : str
        The panel's title.
    file : text stream, optional
        Where to draw (default ``sys.stdout``).
    """

    def __init__(
        self,
        mon: BusMonitor,
        *,
        refresh_hz: float = 4.0,
        title: str = "",
        file: IO[str] | None = None,
    ) -> None:
        self.mon = mon
        self.title = title
        if not (math.isfinite(refresh_hz) and refresh_hz > 0.0):
            raise ConfigError(f"the refresh rate must be a finite number > 0 Hz, got {refresh_hz}")
        self.period_s = 1.0 / refresh_hz
        self._next = 0.0
        self.redraws = 0
        console = Console(file=file) if file is not None else None
        self._live = Live(render(mon, title), console=console, auto_refresh=False)

    def __enter__(self) -> LiveDashboard:
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def start(self) -> None:
        """Start drawing."""
        self._live.start()

    def stop(self) -> None:
        """Draw the last frame and stop (it stays on the screen)."""
        self.redraw()
        self._live.stop()

    def redraw(self) -> None:
        """Draw the state now."""
        self._live.update(render(self.mon, self.title), refresh=True)
        self.redraws += 1

    def tick(self) -> None:
        """Redraw if the refresh period has passed since the last one."""
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.period_s
            self.redraw()


class MonitoredApplication:
    """A node application whose frames — received and sent — also go to a
    :class:`BusMonitor` (``ecu run --monitor``), the dashboard redrawn when the bus is idle
    (the runner's timer ticks) or, under steady traffic, at most once a second after a
    frame: a redraw takes milliseconds, so latency figures taken with it are not the
    node's.

    Parameters
    ----------
    app : Application
        The node application (:class:`~ecu.node.EcuApplication`).
    mon : BusMonitor
        Told of every frame.
    live : LiveDashboard
        Redrawn.
    """

    def __init__(self, app: Any, mon: BusMonitor, live: LiveDashboard) -> None:
        self.app = app
        self.mon = mon
        self.live = live
        self._last = time.monotonic()

    def _sent(self, step: Any) -> Any:
        for out in step.frames:
            m = out.msg
            self.mon.on_message_received(
                can.Message(
                    timestamp=time.time(),
                    arbitration_id=m.arbitration_id,
                    data=m.data,
                    is_extended_id=m.is_extended_id,
                )
            )
        return step

    def on_message(self, msg: can.Message, t_ns: int) -> Any:
        """The application's answer; the frame and the answer go to the monitor."""
        self.mon.on_message_received(msg)
        step = self._sent(self.app.on_message(msg, t_ns))
        now = time.monotonic()
        if now - self._last > 1.0:
            self._last = now
            self.live.tick()
        return step

    def on_timer(self, t_ns: int) -> Any:
        """The application's timer; the dashboard is redrawn when due."""
        step = self._sent(self.app.on_timer(t_ns))
        self._last = time.monotonic()
        self.live.tick()
        return step

    def next_deadline_ns(self) -> int | None:
        """The application's next deadline."""
        deadline: int | None = self.app.next_deadline_ns()
        return deadline


def monitored(app: Any, codec: Any, title: str) -> tuple[Any, LiveDashboard]:
    """``app`` wrapped for ``--monitor`` and its dashboard (started: stop it when done)."""
    mon = BusMonitor(codec)
    live = LiveDashboard(mon, title=title)
    live.start()
    return MonitoredApplication(app, mon, live), live
