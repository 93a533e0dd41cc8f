"""Feedback and an orderly stop for long batch work — the command layer's side of a run.

The computations (``hil simulate``, ``hil bench``, ``hil replay`` …) know nothing of a
terminal: they take a *stroke hook*, ``hook(done) -> bool``, called as the work proceeds
(``done`` strokes or frames so far); a true answer asks them to stop there and return the
results so far. :class:`BatchProgress` is such a hook for a command: it draws a progress
bar on stderr (only on a terminal, and not with ``-q``), redraws a live view it is given
(``--monitor``), and turns the first stop signal (SIGINT, SIGTERM, SIGHUP) into a stop
request, so that the command writes what was done, marked ``partial``; a second signal
stops at once, as before, with nothing written.

The computations import only :func:`progress_only` from here (no terminal, no signals
handled); rich (the ``tui`` extra) is imported when a bar is drawn, and without it there is
no bar.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import IO, Any

from ecu.errors import EcuDobError
from ecu.extras import MissingExtraError, require
from ecu.interrupt import STOP_SIGNALS, Interrupted

StrokeHook = Callable[[int], bool]
"""``hook(done)``: ``done`` units of work finished; return True to stop there."""

REDRAW_S = 0.1
"""Least time between two updates of the bar, s."""

CHECK_EVERY = 32
"""Strokes between two looks at the clock while a bar or a view is drawn."""

log = logging.getLogger("ecu.progress")


def progress_only(hook: StrokeHook | None, offset: int = 0) -> StrokeHook | None:
    """``hook`` shifted by ``offset`` that never asks to stop (for work that must cover the
    strokes already done, e.g. the feed-forward-only run of a stopped simulation)."""
    if hook is None:
        return None
    h = hook

    def report_only(done: int) -> bool:
        h(offset + done)
        return False

    return report_only


def shifted(hook: StrokeHook | None, offset: int) -> StrokeHook | None:
    """``hook`` with ``offset`` added to each count (a second run of the same batch)."""
    if hook is None or offset == 0:
        return hook
    h = hook
    return lambda done: h(offset + done)


def terminal(stream: Any) -> bool:
    """The stream is a terminal."""
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty()) if callable(isatty) else False
    except ValueError:  # a closed stream
        return False


class BatchProgress:
    """A command's progress bar and stop request, usable as a :data:`StrokeHook`.

    Parameters
    ----------
    label : str
        What is running, e.g. ``hil simulate``.
    total : int or None
        Units of work in all (None: unknown, a spinner).
    unit : str
        What is counted (``strokes``, ``frames``).
    enabled : bool, optional
        Draw the bar (default: when ``stream`` is a terminal).
    stream : text stream, optional
        Where the bar goes (default ``sys.stderr``).
    stoppable : bool
        The work asks the hook and stops when told (default). False for work that cannot
        stop early (a bar of its stages only): the stop signals then stop it as before.

    Use as a context manager around the run: inside it the stop signals set
    :attr:`signum` instead of raising (a second one raises
    :class:`~ecu.commandline.Interrupted` at once); leaving it ends the bar and restores the
    signal handlers. An :class:`~ecu.errors.EcuDobError` raised after a stop request (the
    strokes done were too few to evaluate) leaves as the interrupt it was.
    """

    def __init__(
        self,
        label: str,
        total: int | None,
        *,
        unit: str = "strokes",
        enabled: bool | None = None,
        stream: IO[str] | None = None,
        stoppable: bool = True,
    ) -> None:
        self.label = label
        self.stoppable = stoppable
        self.defer = True
        """A stop signal now is a stop request (else it stops at once: a stage that cannot
        end early, e.g. reading a file before its frames are counted)."""
        self.total = total
        self.unit = unit
        self.stream: IO[str] = stream if stream is not None else sys.stderr
        self.enabled = terminal(self.stream) if enabled is None else enabled
        self.signum: int | None = None
        self.done = 0
        self.ticks: list[Callable[[], None]] = []
        """Called on every redraw (e.g. a live dashboard's ``tick``)."""
        self._next = 0.0
        self._next_check: float = math.inf
        self._next_log: float = math.inf
        self._bar: Any = None
        self._task: Any = None
        self._previous: dict[int, Any] = {}

    @classmethod
    def for_command(
        cls,
        args: argparse.Namespace,
        label: str,
        total: int | None,
        *,
        unit: str = "strokes",
        stoppable: bool = True,
    ) -> BatchProgress:
        """The bar of a command: on stderr when it is a terminal, not with ``-q``."""
        quiet = getattr(args, "quiet", 0) > 0
        enabled = not quiet and terminal(sys.stderr)
        return cls(label, total, unit=unit, enabled=enabled, stoppable=stoppable)

    @property
    def stopped(self) -> bool:
        """A stop signal arrived."""
        return self.signum is not None

    @property
    def signal_name(self) -> str:
        """The stop signal's name (``SIGINT`` …), or ``""``."""
        return "" if self.signum is None else signal.Signals(self.signum).name

    def phase(
        self, label: str, total: int | None, unit: str | None = None, *, defer: bool = True
    ) -> None:
        """Start counting a new stage of the work from 0 (``defer``: see :attr:`defer`)."""
        self.defer = defer
        self.label, self.total, self.done = label, total, 0
        self.unit = unit or self.unit
        if self._bar is not None:
            self._bar.update(
                self._task, description=label, total=total, completed=0, unit=self.unit
            )
        self._next = 0.0
        self._start_counting()

    def _start_counting(self) -> None:
        self._next_log = math.inf
        if self.total and log.isEnabledFor(logging.INFO):
            self._next_log = self.total / 10
            log.info("%s: %d %s to do", self.label, self.total, self.unit)
        self._next_check = 0 if self._bar is not None or self.ticks else self._next_log

    def __call__(self, done: int) -> bool:
        """The stroke hook: ``done`` so far; True once a stop was requested."""
        self.done = done
        if done >= self._next_check:
            self._check(done)
        return self.signum is not None

    def _check(self, done: int) -> None:
        if done >= self._next_log and self.total:
            log.info("%s: %.0f %% (%d of %d %s)", self.label, 100 * done / self.total, done,
                     self.total, self.unit)  # fmt: skip
            self._next_log = (math.floor(10 * done / self.total) + 1) * self.total / 10
        if self._bar is not None or self.ticks:
            now = time.monotonic()
            if now >= self._next:
                self._next = now + REDRAW_S
                self.redraw()
            self._next_check = min(done + CHECK_EVERY, self._next_log)
        else:
            self._next_check = self._next_log

    def redraw(self) -> None:
        """Update the bar and the views now."""
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done)
        for tick in self.ticks:
            tick()

    # -- the run ------------------------------------------------------------------------------

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None or not self.defer:
            raise Interrupted(signum)  # the second, or a stage that cannot stop early
        self.signum = signum
        if self.enabled:
            print(
                f"{self.label}: {signal.Signals(signum).name}: stopping, writing the results "
                "so far (again to abort)",
                file=self.stream,
            )

    def __enter__(self) -> BatchProgress:
        if self.stoppable and threading.current_thread() is threading.main_thread():
            self._previous = {sig: signal.signal(sig, self._on_signal) for sig in STOP_SIGNALS}
        if self.enabled:
            try:
                console = require("rich.console", "tui", "the progress bar")
                bars = require("rich.progress", "tui", "the progress bar")
            except MissingExtraError:
                self.enabled = False  # no bar without rich; the command runs all the same
        if self.enabled:
            self._bar = bars.Progress(
                bars.TextColumn("{task.description}"),
                bars.BarColumn(),
                bars.MofNCompleteColumn(),
                bars.TextColumn("{task.fields[unit]}"),
                bars.TimeElapsedColumn(),
                bars.TextColumn("eta"),
                bars.TimeRemainingColumn(),
                console=console.Console(file=self.stream),
                transient=True,
            )
            self._bar.start()
            self._task = self._bar.add_task(self.label, total=self.total, unit=self.unit)
        self._start_counting()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
        if isinstance(exc, EcuDobError) and self.signum is not None:
            raise Interrupted(self.signum) from None  # too little done to report

    def close(self) -> None:
        """End the bar and give the signals back (once)."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def cut_short(self, done: int, requested: int | None) -> bool:
        """A stop signal arrived before the work was done (``requested`` None: unknown,
        so cut short); one after the last unit leaves a whole result."""
        return self.signum is not None and (requested is None or done < requested)

    def note(self, done: int, requested: int | None, unit: str = "strokes") -> str:
        """For a figure's title: ``partial: 300 of 1000 strokes (SIGINT)``, or ``""``."""
        if not self.cut_short(done, requested):
            return ""
        of = "" if requested is None else f" of {requested}"
        return f"partial: {done}{of} {unit} ({self.signal_name})"

    def status(self, prog: str, done: int, requested: int | None, unit: str = "strokes") -> int:
        """The command's exit status: 0, or after a stop that cut the work short
        128 + the signal's number, with one line on stderr saying what was written."""
        if self.signum is None or not self.cut_short(done, requested):
            return 0
        of = "" if requested is None else f" of {requested}"
        print(
            f"{prog}: stopped by {self.signal_name} after {done}{of} {unit}; "
            "the results so far are written, marked partial",
            file=sys.stderr,
        )
        return 128 + self.signum


def mark_partial(
    data: dict[str, Any], progress: BatchProgress, requested: int | None
) -> dict[str, Any]:
    """``data`` (a report's JSON) marked as the partial result of a stopped run:
    ``partial: true``, ``stopped_by`` and the strokes asked for (``strokes`` says those
    done; ``strokes_requested`` is left out when unknown). Unchanged when the run was not
    stopped."""
    if not progress.cut_short(int(data.get("strokes", 0)), requested):
        return data
    out = {**data, "partial": True, "stopped_by": progress.signal_name}
    if requested is not None:
        out["strokes_requested"] = requested
    return out
