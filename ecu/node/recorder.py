"""Recording frames to a log file with python-can's writers, atomically."""

from __future__ import annotations

from pathlib import Path

import can

from ecu.errors import ConfigError
from ecu.io import check_output, discard, publish, stage, writable_log_suffixes


class FrameRecorder:
    """Writes every frame it is handed to ``path`` in the format of its extension.

    The frames go to a temporary file beside ``path``; :meth:`close` with ``ok=True`` moves
    it into place, with ``ok=False`` deletes it. A bad path or extension is a one-line
    :class:`ConfigError` at construction, before anything runs.
    """

    def __init__(self, path: str | Path | None) -> None:
        self._writer: can.Listener | None = None
        self._tmp: Path | None = None
        self._target: Path | None = None
        if path is None:
            return
        target = check_output(path)
        suffixes = writable_log_suffixes()
        if target.suffix.lower() not in suffixes:
            raise ConfigError(
                f"--log {str(target)!r}: unsupported format {target.suffix!r} "
                f"(use {', '.join(suffixes)})"
            )
        self._tmp, self._target = stage(target), target
        try:
            self._writer = can.Logger(str(self._tmp))
        except (ValueError, OSError, ImportError) as exc:
            discard(self._tmp)
            raise ConfigError(f"--log {str(target)!r}: {exc}") from None
        except BaseException:  # a signal while the writer opens: leave nothing behind
            discard(self._tmp)
            raise

    def __call__(self, msg: can.Message) -> None:
        """Record one frame."""
        if self._writer is not None:
            self._writer.on_message_received(msg)

    def close(self, ok: bool) -> None:
        """Finish the file: into place if ``ok``, else removed."""
        if self._writer is not None:
            self._writer.stop()
            self._writer = None
        if self._tmp is None or self._target is None:
            return
        if ok:
            publish(self._tmp, self._target)
        else:
            discard(self._tmp)
        self._tmp = None
