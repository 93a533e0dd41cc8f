"""Running a node as a process: signals, the ready line, the idle timeout."""

from __future__ import annotations

import signal
import sys
import time
from types import FrameType


class StopFlag:
    """Set by SIGINT, SIGTERM or SIGHUP, by a stroke budget, or by an idle bus: the node
    stops in order and writes its report.

    Parameters
    ----------
    idle_timeout_s : float or None
        Stop when nothing has been received for this long (after the first frame).
    """

    def __init__(self, idle_timeout_s: float | None = None) -> None:
        self.signalled = False
        self.reason = ""
        self.idle_timeout_s = idle_timeout_s if idle_timeout_s else None  # 0: never
        self._last_rx: float | None = None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, self._handler)

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.signalled = True
        self.reason = signal.Signals(signum).name

    def received(self) -> None:
        """Note that a frame came in."""
        self._last_rx = time.monotonic()

    def idle(self) -> bool:
        """The bus has been quiet for longer than the idle timeout."""
        if self.idle_timeout_s is None or self._last_rx is None:
            return False
        if time.monotonic() - self._last_rx > self.idle_timeout_s:
            self.reason = "idle"
            return True
        return False


def stop_with_parent() -> None:
    """``preexec_fn`` of a child node: the kernel sends it SIGTERM when its parent dies
    (Linux ``PR_SET_PDEATHSIG``), so a bench killed outright leaves no orphans."""
    if sys.platform != "linux":
        return
    import ctypes

    pr_set_pdeathsig = 1
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)


def announce_ready() -> None:
    """Tell a supervising process (the bench) that the bus is open."""
    print("ready", flush=True)
    sys.stdout.flush()
