"""Recording frames to a log file with python-can's writers, atomically."""

from __future__ import annotations

import contextlib
from pathlib import Path

import can

from ecu.errors import ConfigError
from ecu.io import OutputError, check_output, discard, publish, stage, writable_log_suffixes


class FrameRecorder:
    """Writes every frame it is handed to ``path`` in the format of its extension.

    The frames go to a temporary file beside ``path``; :meth:`close` with ``ok=True`` moves
    it into place, with ``ok=False`` deletes it. A bad path or extension is a one-line
    :class:`ConfigError` at construction, before anything runs. A write that fails (a full
    disk) never raises where the frame is handed over, inside a node's loop: the partial file
    is removed at once, :attr:`error` says why, and :meth:`close` with ``ok=True`` raises it
    as a one-line :class:`~ecu.io.OutputError`.
    """

    def __init__(self, path: str | Path | None) -> None:
        self._writer: can.Listener | None = None
        self._tmp: Path | None = None
        self._target: Path | None = None
        self.error: OutputError | None = None
        """Why the log could not be written (``None`` while it can)."""
        if path is None:
            return
        target = check_output(path)
        suffixes = writable_log_suffixes()
        if target.suffix.lower() not in suffixes:
            raise ConfigError(
                f"--log {str(target)!r}: unsupported format {target.suffix!r} "
                f"(use {', '.join(suffixes)})"
            )
        self._target = target
        try:
            self._tmp = stage(target)
            self._writer = can.Logger(str(self._tmp))
        except (ValueError, OSError, ImportError) as exc:
            self._drop()
            raise ConfigError(f"--log {str(target)!r}: {exc}") from None
        except BaseException:  # a signal while the writer opens: leave nothing behind
            self._drop()
            raise

    def __call__(self, msg: can.Message) -> None:
        """Record one frame (a failed write is kept in :attr:`error`, not raised)."""
        if self._writer is not None:
            try:
                self._writer.on_message_received(msg)
            except OSError as exc:
                self._failed(exc)

    @property
    def failed(self) -> bool:
        """A write failed: the log is lost (the run may stop early)."""
        return self.error is not None

    def close(self, ok: bool) -> None:
        """Finish the file: into place if ``ok``, else removed.

        Raises
        ------
        OutputError
            With ``ok``: the log could not be written (nothing of it is left).
        """
        if self._writer is not None:
            try:
                self._writer.stop()
            except OSError as exc:
                self._failed(exc)
            self._writer = None
        if self._tmp is None or self._target is None:
            if ok and self.error is not None:
                raise self.error
            return
        if ok:
            try:
                publish(self._tmp, self._target)
            except OSError as exc:
                raise self._failed(exc) from None
            self._tmp = None
        else:
            self._drop()

    def _failed(self, exc: OSError) -> OutputError:
        """A write failed: release the file and remove it (no partial log is left)."""
        what = exc.strerror or str(exc)
        error = OutputError(f"cannot write the log {str(self._target)!r}: {what}; nothing written")
        self.error = error
        writer, self._writer = self._writer, None
        if writer is not None:
            with contextlib.suppress(OSError, ValueError):
                writer.stop()  # flushes again and fails again: closes what it can
            file = getattr(writer, "file", None)
            with contextlib.suppress(OSError, ValueError):
                if file is not None:
                    file.close()
        self._drop()
        return error

    def _drop(self) -> None:
        if self._tmp is not None:
            discard(self._tmp)
            self._tmp = None
