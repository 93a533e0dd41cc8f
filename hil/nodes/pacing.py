"""The one pacing loop of the plant: lockstep or real time.

A crank event is the plant's clock. ``realtime``: event k is due at ``t0 + k·T`` (T the
stroke period at the configured speed) and the bus is served until then. ``lockstep``: after
each event the bus is served until the command for the next segment is in, or the command
timeout passes (the plant then holds its last command and counts a deadline miss). The
caller supplies ``serve``: a node process receives from its bus with a wall-clock timeout;
the in-process bench pumps its three applications on virtual time.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Literal

Pacing = Literal["lockstep", "realtime"]

ServeFn = Callable[[float, Callable[[], bool]], None]
"""``serve(until, done)``: serve the bus until ``perf_counter() >= until`` or ``done()``."""


def run_events(
    strokes: int,
    *,
    pacing: Pacing,
    period_s: float,
    command_timeout_s: float,
    event: Callable[[], None],
    serve: ServeFn,
    has_command: Callable[[int], bool],
    stop: Callable[[], bool] = lambda: False,
) -> float:
    """Run ``strokes`` crank events; return the elapsed wall time, s.

    Parameters
    ----------
    event : callable
        Runs the next segment and sends its frames.
    serve : callable
        See :data:`ServeFn`.
    has_command : callable
        ``has_command(k)``: the command for segment k is in.
    stop : callable
        Polled before each event (a signal, a stroke budget).
    """
    t0 = time.perf_counter()
    for k in range(strokes):
        if stop():
            break
        if pacing == "realtime":
            serve(t0 + k * period_s, _never)
        event()
        if pacing == "lockstep":
            serve(time.perf_counter() + command_timeout_s, functools.partial(has_command, k + 1))
    return time.perf_counter() - t0


def _never() -> bool:
    return False
