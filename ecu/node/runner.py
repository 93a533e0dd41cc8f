"""The thin shell of a node: the only code that touches the bus and the clock.

``serve`` feeds received frames and timer ticks to an application object and sends what it
returns, measuring latency from the receipt of the frame that triggered a command to the
moment the command is handed to ``send``.

With ``gc_in_slack`` the garbage collector is off inside the loop and collects only in slack
time: after the frames of a step have been handed to ``send`` (the next crank event is most
of a stroke away) or when the bus is idle, never between a frame's receipt and its command.
Nothing is formatted or logged on the way from a frame to its command.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can

from ecu.node.latency import LatencyHistogram
from ecu.node.report import LatencySummary
from ecu.node.step import Outgoing, Step


class Application(Protocol):
    """What a node application offers its runner."""

    def on_message(self, msg: can.Message, t_ns: int) -> Step: ...

    def on_timer(self, t_ns: int) -> Step: ...

    def next_deadline_ns(self) -> int | None: ...


@dataclass
class NodeStats:
    """What the runner measured."""

    latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    send_errors: int = 0
    received: int = 0
    gc_collections: int = 0

    def latency_summary(self) -> LatencySummary:
        """p50, p99 and max latency, µs (None before the first command)."""
        h = self.latency
        if not h.count or h.max_ns is None:
            return LatencySummary()
        p50, p99 = h.percentile(50), h.percentile(99)
        assert p50 is not None and p99 is not None
        return LatencySummary(p50_us=p50 / 1e3, p99_us=p99 / 1e3, max_us=h.max_ns / 1e3)


SEND_TIMEOUT_S = 0.005
"""How long a send may wait for room in the transmit queue (SocketCAN returns "buffer
full" at once otherwise, and a loaded machine does fill it), s."""


def send_all(
    bus: can.BusABC,
    frames: Iterable[Outgoing],
    stats: NodeStats,
    *,
    measured_id: int | None = None,
) -> None:
    """Send frames; the latency of frames with ``measured_id`` is recorded. Never raises:
    a frame that cannot be sent within :data:`SEND_TIMEOUT_S` is counted and dropped."""
    for out in frames:
        msg = out.msg
        if measured_id is not None and msg.arbitration_id == measured_id and out.t_ref_ns:
            stats.latency.add(time.perf_counter_ns() - out.t_ref_ns)
        try:
            bus.send(msg, timeout=SEND_TIMEOUT_S)
        except can.CanError:
            stats.send_errors += 1


def collect_in_slack(stats: NodeStats) -> None:
    """Collect the generations that are due, as the automatic collector would (the oldest
    one whose count passed its threshold); nothing when none is due."""
    c0, c1, c2 = gc.get_count()
    t0, t1, t2 = gc.get_threshold()
    if c0 < t0:
        return
    gen = 2 if c1 >= t1 and c2 >= t2 else 1 if c1 >= t1 else 0
    gc.collect(gen)
    stats.gc_collections += 1


def serve(
    bus: can.BusABC,
    app: Application,
    *,
    stop: Callable[[], bool],
    measured_id: int | None = None,
    poll_s: float = 0.05,
    on_receive: Callable[[can.Message], Any] | None = None,
    gc_in_slack: bool = False,
) -> NodeStats:
    """Run ``app`` on ``bus`` until ``stop()`` is true.

    Parameters
    ----------
    measured_id : int, optional
        Arbitration id whose send latency is measured (the ECU's command).
    poll_s : float
        Longest wait in ``recv`` when no timer is due, s.
    on_receive : callable, optional
        Called with every received frame (e.g. a log writer).
    gc_in_slack : bool
        Disable the garbage collector in the loop and collect in slack time only (counted
        in :attr:`NodeStats.gc_collections`); the previous state is restored on return.
    """
    stats = NodeStats()
    enabled = gc.isenabled()
    if gc_in_slack:
        gc.disable()
    perf_ns = time.perf_counter_ns
    try:
        while not stop():
            deadline = app.next_deadline_ns()
            if deadline is None:
                timeout = poll_s
            else:
                timeout = max(0.0, min(poll_s, (deadline - perf_ns()) / 1e9))
            msg = bus.recv(timeout=timeout)
            t = perf_ns()
            if msg is not None:
                stats.received += 1
                if on_receive is not None:
                    on_receive(msg)
                frames = app.on_message(msg, t).frames
            else:
                # Only an idle bus proves a partner frame is missing: a node that was not
                # scheduled for a while first drains what queued up, then looks at the clock.
                frames = app.on_timer(t).frames
            if frames:
                send_all(bus, frames, stats, measured_id=measured_id)
            if gc_in_slack and (frames or msg is None):
                collect_in_slack(stats)  # the command is out: slack until the next event
    finally:
        if gc_in_slack and enabled:
            gc.enable()
    return stats
