"""The plant node on a bus: the shell around :class:`PlantApplication`."""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from ecu.node.runner import NodeStats, send_all
from ecu.node.step import Outgoing
from hil.faults import FaultInjector, InjectingBus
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
    injector: FaultInjector | None = None,
) -> float:
    """Run ``strokes`` crank events on ``bus`` (see :func:`hil.nodes.pacing.run_events`);
    return the elapsed wall time, s.

    With an ``injector`` the plant's frames go out through its faults, received commands
    come in through them, the frames they add (an attacker's, babble, flood) are sent at
    each event, and ``plant-restart`` makes the stroke index jump.
    """
    stats = NodeStats()
    out_bus: can.BusABC = bus
    if injector is not None:
        out_bus = InjectingBus(bus, injector, lambda: app.plant.k)

    def serve(until: float, done: Callable[[], bool]) -> None:
        while not done() and (now := time.perf_counter()) < until:
            msg = bus.recv(timeout=until - now)
            if msg is not None:
                if on_receive is not None:
                    on_receive(msg)
                got = [msg] if injector is None else injector.received(msg, app.plant.k)
                for m in got:
                    app.on_message(m)

    def event() -> None:
        k = app.plant.k
        if injector is not None and (jump := injector.node_fault("plant-restart", k)):
            app.first_stroke += jump.arg
        send_all(out_bus, [Outgoing(f) for f in app.event()], stats)
        if injector is not None:
            send_all(bus, [Outgoing(f) for f in injector.due(k)], stats)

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
