"""The plant node on a bus: the shell around :class:`PlantApplication`."""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from ecu.node.runner import NodeStats, send_all
from ecu.node.step import Outgoing
from hil.nodes.pacing import Pacing, run_events
from hil.nodes.plant import PlantApplication


def run_plant(
    bus: can.BusABC,
    app: PlantApplication,
    strokes: int,
    *,
    pacing: Pacing,
    period_s: float,
    command_timeout_s: float,
    stop: Callable[[], bool] = lambda: False,
    on_receive: Callable[[can.Message], object] | None = None,
) -> float:
    """Run ``strokes`` crank events on ``bus`` (see :func:`hil.nodes.pacing.run_events`);
    return the elapsed wall time, s."""
    stats = NodeStats()

    def serve(until: float, done: Callable[[], bool]) -> None:
        while not done() and (now := time.perf_counter()) < until:
            msg = bus.recv(timeout=until - now)
            if msg is not None:
                if on_receive is not None:
                    on_receive(msg)
                app.on_message(msg)

    def event() -> None:
        send_all(bus, [Outgoing(f) for f in app.event()], stats)

    return run_events(
        strokes,
        pacing=pacing,
        period_s=period_s,
        command_timeout_s=command_timeout_s,
        event=event,
        serve=serve,
        has_command=app.has_command,
        stop=stop,
    )
