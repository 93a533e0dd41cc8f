"""Which format a recording is: from its suffix, checked against its content (a file that
is not what its suffix says is refused)."""

from __future__ import annotations

import functools
import re
from pathlib import Path
from typing import Final

from hil.recording.formats.mdf import MDF_MAGIC, MDF_SUFFIXES, is_mdf_bus_log
from hil.recording.formats.me7logger import ME7_BANNER
from hil.recording.mapping import Format
from hil.recording.table import RecordingError, file_head

__all__ = ["TEXT_SUFFIXES", "can_suffixes", "detect_format"]

TEXT_SUFFIXES: Final[frozenset[str]] = frozenset({".csv", ".txt", ".tsv"})
"""Suffixes of delimited text (CSV, ME7Logger, python-can's CSV)."""


@functools.cache
def can_suffixes() -> frozenset[str]:
    """Suffixes python-can reads (also compressed: ``.asc.gz`` …); python-can (which pulls in
    asammdf and pandas) is imported only when a file is not told apart by its suffix first."""
    try:
        from can.io.player import MESSAGE_READERS

        return frozenset(MESSAGE_READERS)
    except ImportError:  # pragma: no cover - python-can without its player module
        return frozenset({".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc"})


_CANDUMP_LINE = re.compile(rb"^\(\s*\d+(\.\d+)?\)\s+\S+\s+[0-9A-Fa-f]+#")


def _is_text(head: bytes) -> bool:
    return b"\x00" not in head


def _first_lines(head: bytes, n: int = 5) -> list[bytes]:
    return [ln.strip() for ln in head.splitlines() if ln.strip()][:n]


def _is_python_can_csv(head: bytes) -> bool:
    lines = _first_lines(head, 1)
    return bool(lines) and lines[0].replace(b" ", b"").lower().startswith(
        b"timestamp,arbitration_id"
    )


_DESCRIBE: Final[dict[str, str]] = {
    "me7logger": "ME7Logger CSV",
    "csv": "CSV",
    "mdf": "MDF file",
    "can": "CAN log",
}


def _sniff_text_kind(head: bytes) -> Format:
    if _is_python_can_csv(head):
        return "can"
    if ME7_BANNER.search(head[:8192].decode("latin-1")):
        return "me7logger"
    return "csv"


def _check_can_text(path: Path, suffix: str, head: bytes) -> None:
    lines = _first_lines(head, 20)
    ok = True
    if suffix == ".log":
        ok = any(_CANDUMP_LINE.match(ln) for ln in lines)
    elif suffix == ".asc":
        low = b"\n".join(lines).lower()
        ok = (b"base" in low and b"timestamps" in low) or low.startswith(b"date")
    elif suffix == ".trc":
        ok = bool(lines) and lines[0].startswith(b";")
    if not ok:
        raise RecordingError(
            f"{str(path)!r} is not a {suffix} CAN log (its content does not match)"
        )


def detect_format(path: str | Path, declared: Format | None = None) -> Format:
    """The format of a recording, from its suffix and checked against its content.

    Parameters
    ----------
    path : path
        The recording.
    declared : {"me7logger", "csv", "mdf", "can"}, optional
        ``mapping.format``; when given it must fit the file (``csv`` also reads an
        ME7Logger file).

    Raises
    ------
    RecordingError
        Missing or empty file, content that is not what the suffix says, or a declared
        format the file is not.

    Examples
    --------
    >>> from hil.recording import detect_format
    >>> detect_format("tests/data/real/log_typical_20180429_140259.csv")
    'me7logger'
    >>> detect_format("tests/data/mvem_faults.csv")  # python-can's CSV: a CAN log
    'can'
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"recording {str(p)!r} does not exist")
    head = file_head(p)
    if not head.strip():
        raise RecordingError(f"recording {str(p)!r} is empty")
    suffixes = [s.lower() for s in p.suffixes]
    suffix = suffixes[-1] if suffixes else ""
    detected: Format
    if suffix == ".gz":
        inner = suffixes[-2] if len(suffixes) >= 2 else ""
        if inner not in can_suffixes():
            raise RecordingError(f"{str(p)!r}: only CAN logs can be read compressed (.asc.gz …)")
        if not head.startswith(b"\x1f\x8b"):
            raise RecordingError(f"{str(p)!r} is not gzip-compressed")
        detected = "can"
    elif suffix in MDF_SUFFIXES:
        if not head.startswith(MDF_MAGIC):
            raise RecordingError(f"{str(p)!r} is not an MDF file (no MDF identification block)")
        if declared in ("mdf", "can"):
            detected = declared
        elif is_mdf_bus_log(p):
            detected = "can"
        else:
            detected = "mdf"
    elif suffix == ".blf":
        if not head.startswith(b"LOGG"):
            raise RecordingError(f"{str(p)!r} is not a BLF file (no LOGG signature)")
        detected = "can"
    elif suffix == ".db":
        if not head.startswith(b"SQLite format 3\x00"):
            raise RecordingError(f"{str(p)!r} is not an SQLite CAN log")
        detected = "can"
    elif suffix in TEXT_SUFFIXES:
        if not _is_text(head):
            raise RecordingError(f"{str(p)!r} is not a text file (binary content)")
        detected = _sniff_text_kind(head)
    elif suffix in can_suffixes():
        if not _is_text(head):
            raise RecordingError(f"{str(p)!r} is not a {suffix} CAN log (binary content)")
        _check_can_text(p, suffix, head)
        detected = "can"
    elif head.startswith(MDF_MAGIC):
        detected = "mdf"
    elif _is_text(head):
        detected = _sniff_text_kind(head)
        if detected == "can":
            raise RecordingError(f"{str(p)!r}: a python-can CSV log needs the suffix .csv")
    else:
        raise RecordingError(
            f"{str(p)!r}: unknown recording format {suffix or '(no suffix)'!r} "
            "(CSV, ME7Logger, MDF .mf4/.mdf, or a python-can CAN log)"
        )
    if declared is None or declared == detected:
        return detected
    if declared == "csv" and detected == "me7logger":
        return "csv"
    if declared == "can" and suffix in can_suffixes():
        return "can"
    raise RecordingError(
        f"mapping.format is {declared!r} but {str(p)!r} is a {_DESCRIBE[detected]}"
    )
