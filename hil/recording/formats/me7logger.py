"""ME7Logger CSV recordings (ISO-8859-1): banner lines (``Logfile created by ME7-Logger``,
``SWNumber = …``, ``Logging with: 20 samples/second``), then the variable names, their
units and their quoted descriptions, then data rows padded with spaces. Read whole
(:func:`read_me7logger`) or in chunks of rows (:func:`open_me7logger`) by the CSV reader
(:mod:`~hil.recording.formats.delimited`), with this format's checks."""

from __future__ import annotations

import re
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Final

from hil.recording.formats.delimited import open_delimited, parse_delimited
from hil.recording.formats.text import Layout, read_text
from hil.recording.mapping import CsvSection
from hil.recording.table import RecordingError, RecordingStream, TimeSeriesTable

__all__ = ["ME7_BANNER", "open_me7logger", "read_me7logger"]

ME7_BANNER: Final[re.Pattern[str]] = re.compile(r"ME7[- ]?Logger", re.IGNORECASE)
"""What an ME7Logger file says in its first 8 KiB."""


def _csv_section(csv: CsvSection | None) -> CsvSection:
    """The layout to read with: ISO-8859-1 unless another encoding is given."""
    cfg = csv or CsvSection(encoding="latin-1")
    encoding = "latin-1" if cfg.encoding == "auto" else cfg.encoding
    return cfg.model_copy(update={"encoding": encoding})


def _check_banner(path: Path, text: str) -> None:
    if not ME7_BANNER.search(text[:8192]):
        raise RecordingError(f"{str(path)!r} is not an ME7Logger log (no 'ME7-Logger' banner)")


def _check_rows(path: Path, lay: Layout) -> None:
    if len(lay.meta_rows) < 2:
        raise RecordingError(
            f"{str(path)!r} is not an ME7Logger log "
            "(no units and descriptions rows under the names)"
        )


def _check_head(path: Path, head: Sequence[str], lay: Layout) -> None:
    _check_banner(path, "\n".join(head))
    _check_rows(path, lay)


def read_me7logger(
    path: str | Path,
    csv: CsvSection | None = None,
    time_source: str | None = "TimeStamp",
) -> TimeSeriesTable:
    """Read an ME7Logger CSV (ISO-8859-1; banner, names, units, quoted descriptions, data).

    The banner's ``key = value`` and ``key: value`` lines become :attr:`TimeSeriesTable.header`
    (``SWNumber``, ``Logging with``, ``Log started at`` …); the quoted row becomes
    :attr:`TimeSeriesTable.descriptions`. An incomplete last line (the logger stopped while
    writing it) is dropped with a warning.

    Raises
    ------
    RecordingError
        Not an ME7Logger log (no banner, or no units and descriptions rows under the names).
    """
    p = Path(path)
    cfg = _csv_section(csv)
    text = read_text(p, cfg.encoding)
    _check_banner(p, text)
    table, lay = parse_delimited(text, p, cfg, time_source, "me7logger")
    _check_rows(p, lay)
    return table


def open_me7logger(
    path: Path,
    csv: CsvSection | None,
    time_source: str | None,
    chunk_samples: int,
    channels: Collection[str] | None = None,
) -> RecordingStream | None:
    """:func:`read_me7logger` in chunks of rows (None: read it whole, its layout is not in
    its first lines); the chunks carry ``channels`` (None: every column)."""
    cfg = _csv_section(csv)
    return open_delimited(
        path, cfg, time_source, "me7logger", chunk_samples, channels, check=_check_head
    )
