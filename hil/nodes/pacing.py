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
from collections import Counter
from collections.abc import Callable
from typing import Literal

from ecu.bus.codec import DecodeStatus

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


class Partners:
    """What the plant hears of its partners: the ECU's ``EcuStatus`` and the TCU's
    ``TorqueRequest`` frames (the start-up handshake and the lockstep pace of the TCU).

    Attributes
    ----------
    ecu_statuses : int
        ``EcuStatus`` frames heard (the ECU's announcements, then one per stroke).
    request_up_to : int or None
        The newest request target heard (unwrapped against the plant's stroke).
    """

    def __init__(self) -> None:
        self.ecu_statuses = 0
        self.request_up_to: int | None = None
        self.requests_heard = 0
        self._after_ecu: set[int] | None = set()  # targets heard since the ECU was; None: started
        # Partner frames refused by their checks, by message and reason: a handshake that
        # times out says what it heard (the ECU's frames signed with another key, say).
        self.refused: dict[str, Counter[str]] = {"EcuStatus": Counter(), "TorqueRequest": Counter()}

    def refuse(self, name: str, reason: str) -> None:
        """A frame of partner message ``name`` failed its checks (``reason``: the decode
        status)."""
        self.refused[name][reason] += 1

    def status(self) -> None:
        """An ``EcuStatus`` came in."""
        self.ecu_statuses += 1

    def request(self, target: int) -> None:
        """A valid ``TorqueRequest`` for stroke ``target`` came in."""
        self.requests_heard += 1
        if self.request_up_to is None or target > self.request_up_to:
            self.request_up_to = target
        if self._after_ecu is not None and self.ecu_statuses:
            # Heard after the ECU was heard, so sent when the ECU was listening: it has it.
            self._after_ecu.add(target)

    def ready(self, first: int, count: int) -> bool:
        """The ECU has announced itself and the TCU's requests for strokes ``first`` …
        ``first + count − 1`` all came after that (so the ECU has them)."""
        after = self._after_ecu
        if after is None:
            return True
        return bool(self.ecu_statuses) and all(t in after for t in range(first, first + count))

    def started(self) -> None:
        """The engine runs: the handshake is over (nothing more is collected)."""
        self._after_ecu = None

    def missing(self, first: int, count: int) -> list[str]:
        """Who the plant is still waiting for, in words."""
        out = []
        if not self.ecu_statuses:
            out.append(f"the ECU ({self._heard('EcuStatus', 'start `ecu run`')})")
        if not self.requests_heard:
            out.append(f"the TCU ({self._heard('TorqueRequest', 'start `hil tcu`')})")
        elif self.ecu_statuses and not self.ready(first, count):
            out.append(
                f"the TCU's requests for strokes {first}…{first + count - 1} after the ECU's "
                "status (is the TCU on the same bus and configuration?)"
            )
        return out

    def _heard(self, name: str, hint: str) -> str:
        """What was heard of partner message ``name`` when none of it was valid."""
        refused = self.refused[name]
        n = sum(refused.values())
        if not n:
            return f"no {name} heard: {hint}"
        if set(refused) == {DecodeStatus.AUTH_FAILED.value}:
            return f"heard {n} {name} frames, none authentic: the key files differ?"
        why = ", ".join(f"{c} {r}" for r, c in refused.most_common())
        return f"heard {n} {name} frames, none valid ({why}): the same DBC and bus.secoc?"
