"""The stop signals: SIGINT, SIGTERM and SIGHUP stop a command the way Ctrl-C does.

:class:`Interrupted` unwinds like a ``KeyboardInterrupt`` (every ``finally`` runs: temporary
files are removed, child processes stopped); the command line (:func:`ecu.commandline.run`)
turns it into one line and the status 128 + the signal's number. :func:`signals_deferred`
holds the signals off around work that must not be cut in the middle.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""The signals that stop a command the way Ctrl-C does (an orderly stop, nothing left)."""


class Interrupted(KeyboardInterrupt):
    """A stop signal arrived (SIGINT, SIGTERM or SIGHUP): unwinds like Ctrl-C, so every
    ``finally`` runs — temporary files are removed and child processes are stopped."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def raise_interrupted(signum: int, frame: FrameType | None) -> None:
    """A signal handler: raise :class:`Interrupted`."""
    raise Interrupted(signum)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold the stop signals off until the block is done (work that must not be cut in the
    middle, e.g. starting or closing a cluster): a signal meanwhile is raised again as the
    block ends, to the handler it would have reached. (Main thread only; elsewhere a no-op.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {sig: signal.signal(sig, lambda n, f: caught.append(n)) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(caught):
            signal.raise_signal(signum)
