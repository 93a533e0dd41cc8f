"""A recorded CAN log's path, checked, and the error of a log that cannot be replayed.

Apart from :mod:`hil.replay` (which imports python-can, and with it asammdf and pandas) so
that the streamed replay of a time-based recording (:mod:`hil.stream`) loads neither: some
70 MB of a process that replays a log in bounded memory. ``hil.replay`` re-exports both.
"""

from __future__ import annotations

from pathlib import Path

from ecu.errors import EcuDobError
from ecu.io import readable_log_suffixes


class ReplayError(EcuDobError):
    """A log that cannot be replayed (unreadable, empty, no engine frames)."""


def check_log_path(path: str | Path) -> Path:
    """A CAN log that exists, in a format python-can reads (else a one-line ReplayError)."""
    p = Path(path)
    if not p.is_file():
        raise ReplayError(f"log {str(p)!r} does not exist")
    suffixes = readable_log_suffixes()
    if p.suffix.lower() not in suffixes:
        raise ReplayError(
            f"log {str(p)!r}: unsupported format {p.suffix!r} (use {', '.join(suffixes)})"
        )
    return p
