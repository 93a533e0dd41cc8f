"""Readers of time-based engine recordings: one function per source, one table out.

Every reader returns a :class:`TimeSeriesTable` (time in seconds, float64 channels by name,
their units). Sources:

- :func:`read_me7logger` — ME7Logger CSV: banner lines (``Logfile created by ME7-Logger``,
  ``SWNumber = …``, ``Logging with: 20 samples/second``), then the variable names, their
  units and their quoted descriptions, then data rows padded with spaces (ISO-8859-1).
- :func:`read_csv` — any CSV with a header row (found after banner lines, or given), an
  optional units row, a time column in seconds. Slow channels that a logger repeats between
  updates are taken as they are.
- :func:`read_mdf` — ASAM MDF 3/4 (``.mf4``, ``.mdf``) through asammdf, channels by name,
  resampled onto the speed channel's time base.
- :func:`read_can` — a CAN log in any format python-can reads, decoded with a user DBC by
  cantools (any byte order, multiplexing, scaling); channels are named ``Message.Signal``,
  each on its own time base, resampled onto the speed signal's.

:func:`detect_format` picks the reader from the suffix and checks the content (a file that
is not what its suffix says is refused). :func:`open_recording` serves the same table as a
stream of sample chunks (:class:`RecordingStream`), reading CSV, ME7Logger, MDF and CAN
logs chunk by chunk in bounded memory. Bad input raises :class:`RecordingError` with one
line, never a traceback.
"""

from __future__ import annotations

import array
import contextlib
import csv as _csv
import functools
import gc
import math
import operator
import re
import sys
from collections.abc import Callable, Collection, Generator, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from ecu.errors import EcuDobError
from hil.logfiles import library_notes, notes_said
from hil.recording.mapping import CsvSection, Format, ImportMapping, short
from hil.recording.plausibility import DbcRanges
from hil.recording.sampling import StepMedian, ValueCounts, resample_onto

__all__ = [
    "CHUNK_SAMPLES",
    "MDF_SUFFIXES",
    "RecordingError",
    "RecordingStream",
    "StepMedian",
    "TimeSeriesTable",
    "ValueCounts",
    "can_suffixes",
    "detect_format",
    "open_recording",
    "read_can",
    "read_csv",
    "read_mdf",
    "read_me7logger",
    "read_recording",
    "resample_onto",
]

FloatArray = NDArray[np.float64]


class RecordingError(EcuDobError):
    """A recording that cannot be imported: unreadable, truncated, not what its suffix says,
    lacking a channel the mapping names, in a unit that does not convert, or a DBC that does
    not parse. The message is one line."""


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return " ".join(text.split())[:300]


@dataclass
class TimeSeriesTable:
    """A time-based recording, whatever its source.

    Attributes
    ----------
    time : ndarray of float64
        Sample times, s, strictly increasing.
    channels : dict of str to ndarray of float64
        Values by channel name, one per sample (NaN where a value is missing).
    units : dict of str to str
        Unit of each channel as the source states it ("" when it states none).
    source_format : str
        ``me7logger``, ``csv``, ``mdf`` or ``can``.
    header : dict of str to str
        Metadata of the source (ME7Logger banner entries, MDF start time, CAN log start …).
    descriptions : dict of str to str
        Descriptive channel names where the source has them (ME7Logger's quoted row).
    warnings : list of str
        What the reader met and handled (a dropped truncated last line …).
    path : str
        The file read.
    ambiguous : dict of str to int
        Names that more than one column has, and how many (``name``, ``name.1`` …): naming
        one of them is refused, as which column is meant is not known.
    """

    time: FloatArray
    channels: dict[str, FloatArray]
    units: dict[str, str]
    source_format: str
    header: dict[str, str] = field(default_factory=dict)
    descriptions: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    path: str = ""
    ambiguous: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.time.size)

    def find(self, name: str) -> str | None:
        """The channel name that ``name`` refers to: exact, else ``name [unit]`` / ``name
        (unit)`` columns, else a unique case-insensitive match; None when there is none.
        A name that several columns have raises (:attr:`ambiguous`)."""
        found = self._find(name)
        if found in self.ambiguous:
            raise RecordingError(
                f"{self.path or 'the log'!r} has {self.ambiguous[found]} columns named "
                f"{short(found)}: which one {short(name)} means is not known (rename them)"
            )
        return found

    def _find(self, name: str) -> str | None:
        if name in self.channels:
            return name
        bare = [c for c in self.channels if _strip_unit(c)[0] == name]
        if len(bare) == 1:
            return bare[0]
        folded = [c for c in self.channels if c.casefold() == name.casefold()]
        return folded[0] if len(folded) == 1 else None

    def channel(self, name: str, key: str = "") -> FloatArray:
        """The values of channel ``name``; a missing one raises, listing what the log has.

        Parameters
        ----------
        name : str
            Channel name.
        key : str
            Mapping key that named it (for the message), e.g. ``mapping.speed.source``.
        """
        found = self.find(name)
        if found is None:
            raise RecordingError(_missing_message(self.path, name, key, list(self.channels)))
        return self.channels[found]

    def unit(self, name: str) -> str:
        """The unit the source states for ``name`` ("" when none)."""
        found = self.find(name)
        if found is None:
            return ""
        return self.units.get(found, "")

    @property
    def sample_period_s(self) -> float:
        """Nominal sample period: the median time step, s (NaN with fewer than 2 samples)."""
        if self.time.size < 2:
            return math.nan
        return float(np.median(np.diff(self.time)))


def _missing_message(path: str, name: str, key: str, have: Sequence[str]) -> str:
    shown = ", ".join(short(n, 40, quoted=False) for n in have[:40])
    shown += f", … ({len(have) - 40} more)" if len(have) > 40 else ""
    by = f" ({key})" if key else ""
    where = f"{path!r}" if path else "the log"
    return f"{where} has no channel {short(name)}{by}; it has: {shown or 'no channels'}"


_UNIT_IN_NAME = re.compile(r"^(.*?)\s*[\[(]([^\[\]()]*)[\])]\s*$")


def _strip_unit(name: str) -> tuple[str, str]:
    """``"nmot [rpm]"`` → ``("nmot", "rpm")``; a name without a bracketed unit → (name, "")."""
    m = _UNIT_IN_NAME.match(name)
    if m and m.group(1):
        return m.group(1), m.group(2).strip()
    return name, ""


# --------------------------------------------------------------------------- detection

MDF_SUFFIXES: Final[frozenset[str]] = frozenset({".mf4", ".mdf", ".dat"})
"""Suffixes of ASAM MDF files."""

TEXT_SUFFIXES: Final[frozenset[str]] = frozenset({".csv", ".txt", ".tsv"})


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
_MDF_MAGIC = (b"MDF     ", b"UnFinMF ")
_ME7_BANNER = re.compile(r"ME7[- ]?Logger", re.IGNORECASE)


def _head(path: Path, n: int = 65536) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(n)
    except OSError as exc:
        raise RecordingError(f"cannot read {str(path)!r}: {exc.strerror}") from None


def _is_text(head: bytes) -> bool:
    return b"\x00" not in head


def _first_lines(head: bytes, n: int = 5) -> list[bytes]:
    return [ln.strip() for ln in head.splitlines() if ln.strip()][:n]


def _is_python_can_csv(head: bytes) -> bool:
    lines = _first_lines(head, 1)
    return bool(lines) and lines[0].replace(b" ", b"").lower().startswith(
        b"timestamp,arbitration_id"
    )


@contextlib.contextmanager
def _open_mdf(path: Path, notes: list[str] | None = None) -> Iterator[Any]:
    """``asammdf.MDF`` of the file, closed on leaving; a file it cannot read raises a
    one-line RecordingError. What asammdf logs meanwhile (a damaged block) goes to
    ``notes`` instead of the terminal (:func:`hil.logfiles.library_notes`).

    A finalised file is given to asammdf as an open file object: asammdf then reads its
    blocks with ``read``. Given a path, it maps the whole file (``mmap``), and every page
    a read touches stays in the resident set until the file is closed: by the end of a
    streamed pass, the whole file (56 MB of a 10⁶-stroke log). An unfinalised file
    (``UnFinMF``) is given by its path, as asammdf finalises a copy of it written through
    such a map (limit: its pages stay resident as it is read).

    Arrow's allocator is set before asammdf is imported
    (:func:`ecu.identify.strokelog.load_pyarrow`): asammdf imports pandas, which imports
    pyarrow, and with Arrow's default allocator a streamed import kept some 20 MB more by
    the millionth stroke written.

    A half-built MDF object whose constructor failed raises again in its ``__del__``; it is
    released here, with that second error silenced, so that nothing prints a traceback
    later (at garbage collection or interpreter exit).
    """
    from ecu.identify.strokelog import load_pyarrow

    load_pyarrow()
    from asammdf import MDF

    file: Any = None
    if _head(path, len(_MDF_MAGIC[0])) == _MDF_MAGIC[0]:
        try:
            file = path.open("rb")
        except OSError as exc:
            raise RecordingError(f"cannot read {str(path)!r}: {exc.strerror}") from None
    try:
        with library_notes("asammdf") as said:
            mdf: Any = None
            error = ""
            hook = sys.unraisablehook
            sys.unraisablehook = lambda _: None
            try:
                try:
                    mdf = MDF(file if file is not None else str(path))
                except Exception as exc:
                    error = _one_line(exc)
                if mdf is None:
                    gc.collect()
            finally:
                sys.unraisablehook = hook
            if mdf is None:
                why = error + notes_said(said, "asammdf")
                raise RecordingError(f"cannot read MDF file {str(path)!r}: {why}")
            try:
                yield mdf
            finally:
                mdf.close()
                if notes is not None:
                    notes += said
    finally:
        if file is not None:
            file.close()


def _is_mdf_bus_log(path: Path) -> bool:
    """An MDF file written by a bus logger (ASAM bus logging: ``CAN_DataFrame`` channels)."""
    with _open_mdf(path) as mdf:
        return any(str(n).startswith("CAN_DataFrame") for n in mdf.channels_db)


_DESCRIBE: Final[dict[str, str]] = {
    "me7logger": "ME7Logger CSV",
    "csv": "CSV",
    "mdf": "MDF file",
    "can": "CAN log",
}


def _sniff_text_kind(head: bytes) -> Format:
    if _is_python_can_csv(head):
        return "can"
    if _ME7_BANNER.search(head[:8192].decode("latin-1")):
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
    head = _head(p)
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
        if not head.startswith(_MDF_MAGIC):
            raise RecordingError(f"{str(p)!r} is not an MDF file (no MDF identification block)")
        if declared in ("mdf", "can"):
            detected = declared
        else:
            detected = "can" if _is_mdf_bus_log(p) else "mdf"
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
    elif head.startswith(_MDF_MAGIC):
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


# --------------------------------------------------------------------------- CSV

_ENCODINGS_AUTO: Final[tuple[str, ...]] = ("utf-8-sig", "latin-1")
_BANNER_KEY = re.compile(r"^\s*([^=:#]{1,40}?)\s*[=:]\s*(.*?)\s*$")


def _read_text(path: Path, encoding: str) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RecordingError(f"cannot read {str(path)!r}: {exc.strerror}") from None
    if not raw.strip():
        raise RecordingError(f"recording {str(path)!r} is empty")
    if b"\x00" in raw[:65536]:
        raise RecordingError(f"{str(path)!r} is not a text file (binary content)")
    for enc in _ENCODINGS_AUTO if encoding == "auto" else (encoding,):
        try:
            return raw.decode(enc)
        except UnicodeDecodeError:
            continue
    raise RecordingError(f"{str(path)!r} is not {encoding} text (mapping.csv.encoding)")


def _decimal_for(lines: Sequence[str], delim: str) -> str:
    """``","`` when a non-comma delimiter separates numbers written with decimal commas."""
    if delim == ",":
        return "."
    sample = [ln for ln in lines if ln.strip()][-5:]
    return "," if any(re.search(r"\d,\d", ln) for ln in sample) else "."


def _guess_delimiter(lines: Sequence[str]) -> str:
    """The delimiter that splits the last lines (data) into the most numeric fields."""
    tail = [ln for ln in lines if ln.strip()][-25:]
    best, best_score = "", (0.0, 0)
    for cand in (",", ";", "\t"):
        counts = sorted(ln.count(cand) for ln in tail)
        n = counts[len(counts) // 2] if counts else 0
        if n == 0:
            continue
        dec = _decimal_for(tail, cand)
        numeric = sum(_numeric(_split(ln, cand), dec) for ln in tail) / len(tail)
        if (numeric, n) > best_score:
            best, best_score = cand, (numeric, n)
    if not best:
        raise RecordingError("no column delimiter found (set mapping.csv.delimiter)")
    return best


def _split(line: str, delim: str) -> list[str]:
    with _csv_errors():
        fields = next(_csv.reader([line], delimiter=delim, skipinitialspace=True))
    return [f.strip() for f in fields]


@contextlib.contextmanager
def _csv_errors() -> Iterator[None]:
    """The csv module's errors (a field over its limit of 131 072 characters, a NUL) as
    one line."""
    try:
        yield
    except _csv.Error as exc:
        raise RecordingError(f"a line that is not CSV text: {_one_line(exc)}") from None


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _numeric(fields: Sequence[str], decimal: str) -> bool:
    """A data row: most of its fields are numbers (a status word or marker may be text)."""
    if decimal != ".":
        fields = [f.replace(decimal, ".") for f in fields]
    numbers = sum(1 for f in fields if f and _is_number(f))
    return numbers >= 1 and numbers * 2 > len(fields)


@dataclass
class _Layout:
    delim: str
    decimal: str
    names_at: int  # 0-based line index of the names row
    meta_rows: list[int]  # units/description rows
    data_at: int  # first data line


def _layout(lines: Sequence[str], header_row: int, delimiter: str) -> _Layout:
    delim = _guess_delimiter(lines) if delimiter == "auto" else delimiter
    decimal = _decimal_for(lines, delim)
    n = len(lines)

    def fields(i: int) -> list[str]:
        return _split(lines[i], delim) if lines[i].strip() else []

    if header_row:
        names_at = header_row - 1
        if names_at >= n or not lines[names_at].strip():
            raise RecordingError(
                f"mapping.csv.header_row = {header_row}: there is no header on that line"
            )
        ncol = len(fields(names_at))
        meta: list[int] = []
        i = names_at + 1
        while i < n and not _numeric(fields(i), decimal):
            if lines[i].strip():
                if len(fields(i)) != ncol or len(meta) >= 3:
                    raise RecordingError(
                        f"line {i + 1} is neither a units row nor data "
                        f"(mapping.csv.header_row = {header_row})"
                    )
                meta.append(i)
            i += 1
        if i >= n:
            raise RecordingError("no data rows after the header")
        return _Layout(delim, decimal, names_at, meta, i)
    # automatic: the first data row (two numeric rows in a row), then walk up through the
    # rows with the same number of fields: names, units, descriptions
    d = -1
    for i in range(n):
        f = fields(i)
        if len(f) >= 2 and _numeric(f, decimal):
            nxt = next((j for j in range(i + 1, n) if lines[j].strip()), -1)
            if nxt < 0 or _numeric(fields(nxt), decimal):
                d = i
                break
    if d < 0:
        raise RecordingError("no data rows found (a CSV with a header and numeric rows)")
    ncol = len(fields(d))
    rows: list[int] = []
    i = d - 1
    while (
        i >= 0 and lines[i].strip() and len(fields(i)) == ncol and not _numeric(fields(i), decimal)
    ):
        rows.append(i)
        i -= 1
    if not rows:
        raise RecordingError(
            f"no header row above the first data row (line {d + 1}); set mapping.csv.header_row"
        )
    rows.reverse()
    return _Layout(delim, decimal, rows[0], rows[1:], d)


def _banner(lines: Sequence[str]) -> dict[str, str]:
    header: dict[str, str] = {}
    free: list[str] = []
    for ln in lines:
        s = ln.strip()
        if not s or set(s) <= {"#", "-", "=", "*"}:
            continue
        m = _BANNER_KEY.match(s)
        if m and m.group(1).strip():
            header[m.group(1).strip()] = m.group(2)
        else:
            free.append(s.strip("# "))
    if free:
        header["banner"] = " | ".join(free)
    return header


_PARSE_ROWS: Final[int] = 4096
"""Rows turned into numbers at a time by :func:`_to_float_columns` (the whole-file reader's
rows; a streamed chunk is fewer): the cells of the columns read are Python strings while
they are parsed, some 60 bytes each (4096 rows of 45 columns: 11 MB)."""

_NA_CELLS: Final[frozenset[str]] = frozenset({"", "nan", "NaN", "-nan", "inf", "-inf"})
"""Cells that are missing values (``inf`` and ``-inf`` written out are a logger's "no
value", as the readers always took them; ``Inf``, ``+inf``, ``infinity`` … are infinite)."""

_INFINITY = re.compile(r"[+-]?inf(inity)?", re.IGNORECASE)


def _cell_value(cell: str, decimal: str) -> float:
    """One cell of a delimited file as a number; NaN for a missing value or text.

    The rule of the readers' former engine (pandas' C parser with ``skipinitialspace``,
    the ``na_values`` of :data:`_NA_CELLS` and text coerced to NaN): a decimal number with
    an optional sign and exponent, the decimal mark ``decimal``, blanks around it; Python's
    ``float`` reads more (digit separators ``1_000``, non-ASCII digits), which is text here
    as it was there (``tests/test_import_cells.py`` compares the two).

    Limits: ``float`` rounds correctly; pandas' parser ("high" precision) gave the same
    double for every number of at most 15 significant digits whose decimal exponent is
    within ±22 (every logger's numbers), and might differ in the last bit beyond. An
    infinity spelled otherwise than in :data:`_NA_CELLS` (``Inf``, ``+infinity``) is
    infinite, a number too large for a double (``1e999``) text: pandas read those by the
    other cells of their column (and so of their chunk), here the cell alone decides.
    """
    s = cell.strip()
    if decimal != ".":
        s = s.replace(decimal, ".")
    if s in _NA_CELLS or "_" in s or not s.isascii():
        return math.nan
    try:
        v = float(s)
    except ValueError:
        return math.nan
    if math.isinf(v) and not _INFINITY.fullmatch(s):
        return math.nan  # "1e999": too large for a double, text to the former engine
    return v


def _column_values(cells: Sequence[str], decimal: str, plain: bool) -> FloatArray:
    """:func:`_cell_value` of every cell of a column. With ``plain`` (the cells are ASCII
    without ``_``), numpy converts them all at once (its string to float cast is ``float``);
    an empty or text cell sends the column cell by cell, and a non-finite value is read
    again by the rule (``inf`` is a missing value, ``1e999`` text)."""
    if plain:
        a = np.array(cells, dtype=np.str_)
        if decimal != ".":
            a = np.char.replace(a, decimal, ".")
        try:
            v: FloatArray = a.astype(np.float64)
        except ValueError:
            pass
        else:
            for i in np.flatnonzero(~np.isfinite(v)).tolist():
                v[i] = _cell_value(cells[i], decimal)
            return v
    return np.array([_cell_value(c, decimal) for c in cells], dtype=np.float64)


def _to_float_columns(
    data_lines: Sequence[str],
    ncol: int,
    delim: str,
    decimal: str,
    usecols: Sequence[int] | None = None,
) -> dict[int, FloatArray]:
    """The columns ``usecols`` (None: all ``ncol``) of data lines as float64, by index (text
    and missing cells NaN: :func:`_cell_value`). The lines are split as :func:`_split` splits
    them (the :mod:`csv` module), :data:`_PARSE_ROWS` at a time, keeping only the cells of
    the columns asked for: memory in proportion to those, never to the whole line."""
    cols = list(range(ncol)) if usecols is None else list(dict.fromkeys(usecols))
    parts: dict[int, list[FloatArray]] = {j: [] for j in cols}
    if not cols:
        return {}
    pick = operator.itemgetter(*cols)
    last = max(cols)
    for a in range(0, len(data_lines), _PARSE_ROWS):
        block = data_lines[a : a + _PARSE_ROWS]
        text = "\n".join(block)
        plain = text.isascii() and "_" not in text
        if '"' in text:
            split: Iterable[Sequence[str]] = _csv.reader(
                block, delimiter=delim, skipinitialspace=True
            )
        else:
            # without quotes the csv module's fields are str.split's (but for the blanks
            # after a delimiter, which no number is read with), up to the last one needed
            split = (ln.split(delim, last + 1) for ln in block)
        rows = map(pick, split)
        with _csv_errors():
            cells: list[Sequence[str]] = (
                [list(rows)] if len(cols) == 1 else list(zip(*rows, strict=True))
            )
        for j, column in zip(cols, cells, strict=True):
            parts[j].append(_column_values(column, decimal, plain))
    return {
        j: (np.concatenate(p) if len(p) > 1 else p[0]) if p else np.zeros(0)
        for j, p in parts.items()
    }


@dataclass
class _Header:
    cols: list[str]
    units: dict[str, str]
    descriptions: dict[str, str]
    banner: dict[str, str]
    ambiguous: dict[str, int]


def _header_of(lines: Sequence[str], lay: _Layout) -> _Header:
    """Column names (unique, none empty), units and descriptions of a delimited file."""
    names = _split(lines[lay.names_at], lay.delim)
    meta = [(_split(lines[i], lay.delim), lines[i]) for i in lay.meta_rows]
    units_row: list[str] | None = None
    desc_row: list[str] | None = None
    for fields_, raw in meta:
        quoted = raw.count('"') >= 2 * sum(1 for f in fields_ if f)
        if quoted and desc_row is None:
            desc_row = fields_
        elif units_row is None:
            units_row = fields_
    # column names: unique, none empty
    seen: dict[str, int] = {}
    cols: list[str] = []
    for j, nm in enumerate(names):
        nm = nm or f"column{j + 1}"
        if nm in seen:
            seen[nm] += 1
            nm = f"{nm}.{seen[nm]}"
        else:
            seen[nm] = 0
        cols.append(nm)
    units: dict[str, str] = {}
    for j, nm in enumerate(cols):
        u = units_row[j] if units_row is not None and j < len(units_row) else ""
        units[nm] = u or _strip_unit(nm)[1]
    descriptions = {}
    if desc_row is not None:
        descriptions = {nm: d for nm, d in zip(cols, desc_row, strict=False) if d}
    ambiguous = {nm: n + 1 for nm, n in seen.items() if n}
    return _Header(cols, units, descriptions, _banner(lines[: lay.names_at]), ambiguous)


def _field_count(line: str, delim: str) -> int:
    return len(_split(line, delim)) if '"' in line else line.count(delim) + 1


def _parse_delimited(
    text: str, path: Path, csv: CsvSection, time_source: str | None, source_format: str
) -> tuple[TimeSeriesTable, _Layout, list[str]]:
    lines = text.splitlines()
    try:
        lay = _layout(lines, csv.header_row, csv.delimiter)
    except RecordingError as exc:
        raise RecordingError(f"{str(path)!r}: {exc}") from None
    head = _header_of(lines, lay)
    cols = head.cols
    ncol = len(cols)
    warnings: list[str] = []
    body = [(i, ln) for i, ln in enumerate(lines[lay.data_at :], start=lay.data_at) if ln.strip()]
    counts = [_field_count(ln, lay.delim) for _, ln in body]
    if body and counts[-1] < ncol:
        warnings.append(_incomplete_warning(body[-1][0], counts[-1], ncol))
        body, counts = body[:-1], counts[:-1]
    bad = next((k for k, c in enumerate(counts) if c != ncol), None)
    if bad is not None:
        raise RecordingError(_bad_line_message(path, body[bad][0], counts[bad], ncol))
    if len(body) < 2:
        raise RecordingError(f"{str(path)!r} has fewer than two data rows")
    values = _to_float_columns([ln for _, ln in body], ncol, lay.delim, lay.decimal)
    channels = {c: values[j] for j, c in enumerate(cols)}
    units = dict(head.units)
    table = TimeSeriesTable(
        time=np.empty(0),
        channels=channels,
        units=units,
        source_format=source_format,
        header=head.banner,
        descriptions=head.descriptions,
        warnings=warnings,
        path=str(path),
        ambiguous=head.ambiguous,
    )
    tname = _time_name(table, cols, time_source, path)
    t = channels.pop(tname)
    units.pop(tname, None)
    _set_time(table, t, tname)
    return table, lay, cols


def _incomplete_warning(index: int, count: int, ncol: int) -> str:
    return f"the last line ({index + 1}) is incomplete ({count} of {ncol} fields): dropped"


def _bad_line_message(path: Path, index: int, count: int, ncol: int) -> str:
    return (
        f"{str(path)!r} line {index + 1} has {count} fields, the header {ncol}"
        " (truncated or corrupt)"
    )


def _time_name(
    table: TimeSeriesTable, cols: Sequence[str], time_source: str | None, path: Path
) -> str:
    tname = cols[0] if time_source is None else table.find(time_source)
    if tname is None:
        assert time_source is not None
        raise RecordingError(
            _missing_message(str(path), time_source, "mapping.time.source", list(cols))
        )
    return tname


def _dropped(n: int, tname: str) -> str:
    return f"{n} samples whose time ({short(tname)}) is missing or does not increase: dropped"


def _too_few(tname: str) -> RecordingError:
    return RecordingError(f"fewer than two samples with increasing time in {short(tname)}")


def _no_numbers(tname: str) -> RecordingError:
    return RecordingError(f"time column {short(tname)} holds no numbers (mapping.time.source)")


def _set_time(table: TimeSeriesTable, t: FloatArray, tname: str) -> None:
    """Install the time axis: drop rows whose time is missing or does not increase."""
    finite = np.isfinite(t)
    if not finite.any():
        raise _no_numbers(tname)
    prev = np.maximum.accumulate(np.where(finite, t, -np.inf))
    keep = finite.copy()
    keep[1:] &= t[1:] > prev[:-1]
    dropped = int(finite.size - keep.sum())
    if dropped:
        table.warnings.append(_dropped(dropped, tname))
    if keep.sum() < 2:
        raise _too_few(tname)
    table.time = np.ascontiguousarray(t[keep], dtype=np.float64)
    for k, v in table.channels.items():
        table.channels[k] = np.ascontiguousarray(v[keep])


def read_csv(
    path: str | Path,
    csv: CsvSection | None = None,
    time_source: str | None = None,
) -> TimeSeriesTable:
    """Read any CSV with a header row.

    Parameters
    ----------
    path : path
        The file.
    csv : CsvSection, optional
        Header row (0: found after banner lines), encoding, delimiter.
    time_source : str, optional
        Time column, s; the first column when None.

    Returns
    -------
    TimeSeriesTable
        ``source_format = "csv"``; a row of units under the names (if any) gives the units,
        else a unit in brackets in the name (``rpm [1/min]``).
    """
    p = Path(path)
    cfg = csv or CsvSection()
    text = _read_text(p, cfg.encoding)
    table, _, _ = _parse_delimited(text, p, cfg, time_source, "csv")
    return table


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
    cfg = csv or CsvSection(encoding="latin-1")
    encoding = "latin-1" if cfg.encoding == "auto" else cfg.encoding
    text = _read_text(p, encoding)
    if not _ME7_BANNER.search(text[:8192]):
        raise RecordingError(f"{str(p)!r} is not an ME7Logger log (no 'ME7-Logger' banner)")
    table, lay, _ = _parse_delimited(
        text, p, cfg.model_copy(update={"encoding": encoding}), time_source, "me7logger"
    )
    if len(lay.meta_rows) < 2:
        raise RecordingError(
            f"{str(p)!r} is not an ME7Logger log (no units and descriptions rows under the names)"
        )
    return table


# --------------------------------------------------------------------------- MDF


def read_mdf(
    path: str | Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    *,
    base: str | None = None,
    max_gap_samples: float = 2.0,
    held: Collection[str] = (),
) -> TimeSeriesTable:
    """Read channels of an ASAM MDF file by name, resampled onto one time base.

    Parameters
    ----------
    path : path
        ``.mf4`` / ``.mdf``.
    required : sequence of str
        Channels that must be there (a missing one raises, listing the file's channels).
    optional : sequence of str
        Channels taken when present.
    base : str, optional
        Channel whose time stamps are the base (default the first required one, the speed).
    max_gap_samples : float
        Gap rule of :func:`resample_onto`.
    held : collection of str
        Channels taken onto the base by zero-order hold instead of interpolation.
    """
    from asammdf import Signal

    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"recording {str(p)!r} does not exist")
    notes: list[str] = []
    with _open_mdf(p, notes) as mdf:
        names = list(mdf.channels_db)
        missing = [n for n in required if n not in mdf.channels_db]
        if missing:
            raise RecordingError(_missing_message(str(p), missing[0], "", names))
        signals: dict[str, Signal] = {}
        for n in [*required, *(o for o in optional if o in mdf.channels_db)]:
            if n in signals:
                continue
            group, index = _mdf_entry(mdf, n, p)
            try:
                sig = mdf.get(n, group=group, index=index)
            except Exception as exc:
                raise RecordingError(
                    f"cannot read channel {short(n)} of {str(p)!r}: {_one_line(exc)}"
                ) from None
            assert isinstance(sig, Signal)
            signals[n] = sig
        header = _mdf_header(mdf)
    base_name = base or (required[0] if required else None)
    if base_name is None or base_name not in signals:
        raise RecordingError(f"no base channel to resample {str(p)!r} onto")
    series = {n: _signal_arrays(n, s, p) for n, s in signals.items()}
    tb = series[base_name][0]
    if tb.size < 2:
        raise RecordingError(f"channel {short(base_name)} of {str(p)!r} has fewer than two samples")
    table = TimeSeriesTable(
        time=np.empty(0),
        channels={
            n: (y if n == base_name else resample_onto(t, y, tb, max_gap_samples, hold=n in held))
            for n, (t, y) in series.items()
        },
        units={n: str(s.unit or "") for n, s in signals.items()},
        source_format="mdf",
        header=header,
        descriptions={n: str(s.comment) for n, s in signals.items() if s.comment},
        path=str(p),
        warnings=_mdf_notes(notes),
    )
    _set_time(table, tb, base_name)
    return table


def _mdf_header(mdf: Any) -> dict[str, str]:
    """Version and start time of an MDF file (a start time that does not read is left out:
    a damaged header block)."""
    header = {"mdf_version": str(mdf.version)}
    with contextlib.suppress(Exception):
        start = mdf.header.start_time
        if start is not None:
            header["start_time"] = str(start)
    return header


def _mdf_notes(notes: list[str]) -> list[str]:
    return [f"asammdf met trouble reading the file{notes_said(notes, 'first')}"] if notes else []


def _mdf_entry(mdf: Any, name: str, path: Path) -> tuple[int, int]:
    """Group and index of channel ``name``; a name in several places is refused."""
    entries = mdf.channels_db[name]
    if len(entries) > 1:
        raise RecordingError(
            f"{str(path)!r} has a channel {short(name)} in {len(entries)} places (groups "
            f"{', '.join(str(g) for g, _ in entries[:8])}): which one is meant is not known"
        )
    return tuple(entries[0])


def _signal_arrays(name: str, sig: Any, path: Path) -> tuple[FloatArray, FloatArray]:
    samples = np.asarray(sig.samples)
    if samples.ndim != 1 or samples.dtype.kind not in "biuf":
        raise RecordingError(
            f"channel {name!r} of {str(path)!r} is not a numeric scalar ({samples.dtype})"
        )
    y = samples.astype(np.float64)
    bits = getattr(sig, "invalidation_bits", None)
    if bits is not None:
        y[np.asarray(bits, dtype=bool)] = np.nan
    t = np.asarray(sig.timestamps, dtype=np.float64)
    return t, y


# --------------------------------------------------------------------------- CAN


def _load_dbc(dbc: str | Path) -> Any:
    import cantools

    p = Path(dbc)
    if not p.is_file():
        raise RecordingError(f"DBC {str(p)!r} does not exist")
    try:
        db = cantools.database.load_file(str(p))
    except Exception as exc:
        raise RecordingError(f"DBC {str(p)!r} does not parse: {_one_line(exc)}") from None
    if not hasattr(db, "messages") or not db.messages:
        raise RecordingError(f"DBC {str(p)!r} defines no CAN messages")
    return db


def _dbc_signals(db: Any) -> list[str]:
    return [f"{m.name}.{s.name}" for m in db.messages for s in m.signals]


class _CanPlan:
    """The signals of a CAN log to decode with a DBC, and the decoded values frame by frame
    (the one decoder of :func:`read_can` and its streamed form)."""

    def __init__(
        self, path: Path, dbc: str | Path, required: Sequence[str], optional: Sequence[str]
    ) -> None:
        if not path.is_file():
            raise RecordingError(f"recording {str(path)!r} does not exist")
        self.path = path
        self.dbc = dbc
        self.required = list(required)
        db = _load_dbc(dbc)
        self.db = db
        self.wanted: dict[tuple[int, bool], tuple[Any, list[str]]] = {}
        self.taken: list[str] = []
        for name in [*required, *optional]:
            msg_name, _, sig_name = name.partition(".")
            try:
                msg = db.get_message_by_name(msg_name)
                msg.get_signal_by_name(sig_name)
            except KeyError:
                if name in required:
                    raise RecordingError(
                        _missing_message(f"DBC {dbc!s}", name, "", _dbc_signals(db))
                    ) from None
                continue
            key = (int(msg.frame_id), bool(msg.is_extended_frame))
            self.wanted.setdefault(key, (msg, []))[1].append(sig_name)
            self.taken.append(name)
        self.signals = {
            f"{m.name}.{n}": m.get_signal_by_name(n)
            for m, sigs in self.wanted.values()
            for n in sigs
        }
        self.ranges = DbcRanges(self.signals)  # a value outside is no measurement
        self.count = self.undecodable = 0
        self.notes: list[str] = []
        self.seen_ids: set[tuple[int, bool]] = set()

    def frames(self) -> Generator[tuple[str, float, float], None, None]:
        """``(Message.Signal, timestamp, value)`` of every decoded signal, in file order."""
        import can

        db, p = self.db, self.path
        self.count = self.undecodable = 0
        self.seen_ids = set()
        self.ranges = DbcRanges(self.signals)
        try:
            with library_notes("can") as self.notes, can.LogReader(str(p)) as reader:
                for m in reader:
                    if m.is_error_frame or m.is_remote_frame:
                        continue
                    self.count += 1
                    key = (int(m.arbitration_id), bool(m.is_extended_id))
                    self.seen_ids.add(key)
                    hit = self.wanted.get(key)
                    if hit is None:
                        continue
                    msg, sigs = hit
                    if len(m.data) != msg.length:
                        raise RecordingError(
                            f"CAN log {str(p)!r}: a frame 0x{key[0]:X} of {len(m.data)} bytes, "
                            f"but the DBC's {short(msg.name)} has {msg.length}: a DBC of "
                            "another matrix?"
                        )
                    try:
                        decoded = db.decode_message(
                            key[0],
                            bytes(m.data),
                            decode_choices=False,
                            scaling=True,
                            force_extended_id=key[1],
                        )
                    except Exception:
                        self.undecodable += 1
                        continue
                    for sig in sigs:
                        if sig in decoded:
                            n = f"{msg.name}.{sig}"
                            yield n, float(m.timestamp), self.ranges(n, float(decoded[sig]))
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(f"cannot read CAN log {str(p)!r}: {_one_line(exc)}") from None

    def warnings(self) -> list[str]:
        """Frames that did not decode, values outside their DBC range, python-can's notes."""
        out = [f"{self.undecodable} frames did not decode with the DBC: skipped"]
        out = out[: bool(self.undecodable)] + self.ranges.warnings()
        if self.notes:
            out.append(
                f"python-can skipped what it could not read{notes_said(self.notes, 'first')}"
            )
        return out

    def check(self, counts: dict[str, int]) -> None:
        """After :meth:`frames`: a log without frames, or without a required signal."""
        p = self.path
        if self.count == 0:
            raise RecordingError(
                f"CAN log {str(p)!r} holds no frames (empty or not a CAN log)"
                + notes_said(self.notes, "python-can")
            )
        for n in self.required:
            if not counts.get(n):
                msg = self.db.get_message_by_name(n.partition(".")[0])
                ids = ", ".join(f"0x{i:X}" for i, _ in sorted(self.seen_ids)[:30])
                raise RecordingError(
                    f"CAN log {str(p)!r} has no frame with {short(n, quoted=False)} (message "
                    f"{short(msg.name, quoted=False)}, id 0x{msg.frame_id:X}); the ids in the "
                    f"log: {ids}"
                )

    def units(self, names: Sequence[str]) -> dict[str, str]:
        out: dict[str, str] = {}
        for n in names:
            msg_name, _, sig_name = n.partition(".")
            unit = self.db.get_message_by_name(msg_name).get_signal_by_name(sig_name).unit
            out[n] = str(unit or "")
        return out


def read_can(
    path: str | Path,
    dbc: str | Path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    *,
    base: str | None = None,
    max_gap_samples: float = 2.0,
    held: Collection[str] = (),
) -> TimeSeriesTable:
    """Decode a CAN log (any python-can format) with a DBC; channels ``Message.Signal``.

    Each signal keeps its own time base (a multiplexed signal only has the frames of its
    multiplexer value) and is resampled onto the base signal's time stamps (default the
    first required one, the speed) by :func:`resample_onto` (by zero-order hold for the
    channels in ``held``). Time starts at the base signal's first frame (the absolute
    start is ``header["start_timestamp"]``).

    Raises
    ------
    RecordingError
        DBC that does not parse, a channel the DBC lacks (listing its ``Message.Signal``
        names), a log that python-can cannot read, or no frames of a required message.
    """
    p = Path(path)
    plan = _CanPlan(p, dbc, required, optional)
    # packed doubles, 16 bytes per decoded value (a list of floats takes 64)
    times: dict[str, array.array[float]] = {n: array.array("d") for n in plan.taken}
    values: dict[str, array.array[float]] = {n: array.array("d") for n in plan.taken}
    for n, t, v in plan.frames():
        times[n].append(t)
        values[n].append(v)
    plan.check({n: len(times[n]) for n in plan.taken})
    frames = plan.count
    taken = plan.taken
    base_name = base or required[0]
    tb_abs = np.frombuffer(times[base_name], dtype=np.float64).copy()
    t0 = float(tb_abs.min())
    channels: dict[str, FloatArray] = {}
    for n in taken:
        if not times[n]:
            continue
        ts = np.frombuffer(times.pop(n), dtype=np.float64)
        ys = np.frombuffer(values.pop(n), dtype=np.float64)
        channels[n] = (
            ys if n == base_name else resample_onto(ts, ys, tb_abs, max_gap_samples, hold=n in held)
        )
    units = plan.units(list(channels))
    table = TimeSeriesTable(
        time=np.empty(0),
        channels=channels,
        units=units,
        source_format="can",
        header={"start_timestamp": repr(t0), "frames": str(frames), "dbc": str(dbc)},
        path=str(p),
        warnings=plan.warnings(),
    )
    order = np.argsort(tb_abs, kind="stable")
    if not np.all(order == np.arange(order.size)):
        tb_abs = tb_abs[order]
        table.channels = {k: v[order] for k, v in table.channels.items()}
    _set_time(table, tb_abs - t0, base_name)
    return table


# --------------------------------------------------------------------------- dispatch


def read_recording(
    path: str | Path,
    mapping: ImportMapping,
    dbc: str | Path | None = None,
    *,
    fmt: Format | None = None,
) -> TimeSeriesTable:
    """Read a recording with the reader its (detected) format needs.

    Parameters
    ----------
    path : path
        The recording.
    mapping : ImportMapping
        Names the channels (MDF and CAN read only those) and the CSV layout.
    dbc : path, optional
        DBC of a CAN log; default ``mapping.can.dbc``.
    fmt : str, optional
        The format, if already detected.
    """
    kind = fmt or detect_format(path, mapping.format)
    required, optional, held = _stream_channels(mapping)
    if kind == "me7logger":
        return read_me7logger(path, mapping.csv, mapping.time.source or "TimeStamp")
    if kind == "csv":
        return read_csv(path, mapping.csv, mapping.time.source)
    if kind == "mdf":
        return read_mdf(
            path,
            required,
            optional,
            base=mapping.speed.source,
            max_gap_samples=mapping.resample.max_gap_samples,
            held=held,
        )
    db = dbc if dbc is not None else mapping.can.dbc
    if db is None:
        raise RecordingError(f"{str(path)!r} is a CAN log: it needs a DBC (--dbc FILE)")
    return read_can(
        path,
        db,
        required,
        optional,
        base=mapping.speed.source,
        max_gap_samples=mapping.resample.max_gap_samples,
        held=held,
    )


# --------------------------------------------------------------------------- streams

CHUNK_SAMPLES: Final[int] = 1024
"""Samples per chunk of a streamed recording by default. What a chunk holds grows with its
samples (an ME7Logger row is some 540 characters) and with the strokes they make: at
20 Hz and 3 000 rpm a sample is six strokes of a six-cylinder, and 1024 samples hold some
6 000 strokes, the resampler's and the Parquet writer's pieces (4096 took some 10 MB more,
and is no faster: the parsing or decoding of every line or frame is the time)."""

_HEAD_LINES: Final[int] = 4096
"""Lines of a delimited file searched for its layout (names, units, first data rows)."""

_TAIL_LINES: Final[int] = 25
"""Last non-empty lines that decide the delimiter and the decimal mark."""

_LINE_BREAKS: Final[str] = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
"""What :meth:`str.splitlines` splits at."""

Chunk = tuple[FloatArray, dict[str, FloatArray]]
"""Sample times (s) and the channels by name, for consecutive samples."""


@dataclass
class RecordingStream:
    """A time-based recording read in chunks of samples, in bounded memory.

    Attributes
    ----------
    table : TimeSeriesTable
        Its channels (empty arrays), units, header, descriptions and warnings: what
        :func:`hil.recording.check_units` and the summary need, without the samples.
    samples : int
        Samples (after dropping those whose time does not increase).
    t_first, t_last : float
        First and last sample time, s.
    period : float
        Nominal sample period, the median time step, s.
    chunked : bool
        Read from the file chunk by chunk (False: the reader holds the whole recording,
        e.g. an MDF file, a CAN log, or a CSV whose layout was not found in its first lines).
    """

    table: TimeSeriesTable
    samples: int
    t_first: float
    t_last: float
    period: float
    chunked: bool
    _source: Callable[[], Iterator[Chunk]]

    def chunks(self) -> Iterator[Chunk]:
        """The samples, chunk by chunk, in time order (each call reads them again)."""
        return self._source()

    @classmethod
    def of_table(
        cls, table: TimeSeriesTable, chunk_samples: int = CHUNK_SAMPLES
    ) -> RecordingStream:
        """A recording already in memory, served in chunks (views)."""
        step = max(1, int(chunk_samples))

        def source() -> Iterator[Chunk]:
            n = len(table)
            for a in range(0, n, step):
                s = slice(a, a + step)
                yield table.time[s], {k: v[s] for k, v in table.channels.items()}

        skeleton = TimeSeriesTable(
            time=np.zeros(0),
            channels={k: np.zeros(0) for k in table.channels},
            units=dict(table.units),
            source_format=table.source_format,
            header=dict(table.header),
            descriptions=dict(table.descriptions),
            warnings=list(table.warnings),
            path=table.path,
            ambiguous=dict(table.ambiguous),
        )
        return cls(
            table=skeleton,
            samples=len(table),
            t_first=float(table.time[0]),
            t_last=float(table.time[-1]),
            period=table.sample_period_s,
            chunked=False,
            _source=source,
        )


def _iter_lines(path: Path, encoding: str, block: int = 1 << 18) -> Iterator[str]:
    """The lines of a text file as ``text.splitlines()`` gives them, read ``block`` bytes
    at a time (the text of a block is held twice, and its lines once, while they are
    served)."""
    import codecs

    dec = codecs.getincrementaldecoder(encoding)("strict")
    carry = ""
    try:
        with path.open("rb") as f:
            while True:
                raw = f.read(block)
                final = not raw
                text = carry + dec.decode(raw, final=final)
                if final:
                    yield from text.splitlines()
                    return
                # the line after the last break goes on in the next block, and so may a
                # "\r" at the end (the first half of a "\r\n")
                end = len(text) - 1 if text.endswith("\r") else len(text)
                cut = max(text.rfind(c, 0, end) for c in _LINE_BREAKS)
                carry = text[cut + 1 :]
                yield from text[: cut + 1].splitlines()
    except OSError as exc:
        raise RecordingError(f"cannot read {str(path)!r}: {exc.strerror}") from None


@dataclass
class _Scan:
    encoding: str
    head: list[str]
    lines: int


def _scan(path: Path, encoding: str) -> tuple[_Scan, list[str]]:
    """One pass over the text: its encoding (``auto``: UTF-8, else ISO-8859-1), its first
    lines and its last non-empty ones after those."""
    import collections

    raw = _head(path)
    if b"\x00" in raw:
        raise RecordingError(f"{str(path)!r} is not a text file (binary content)")
    for enc in _ENCODINGS_AUTO if encoding == "auto" else (encoding,):
        head: list[str] = []
        tail: collections.deque[str] = collections.deque(maxlen=_TAIL_LINES)
        n = 0
        content = False
        try:
            for ln in _iter_lines(path, enc):
                if n < _HEAD_LINES:
                    head.append(ln)
                elif ln.strip():
                    tail.append(ln)
                content = content or bool(ln.strip())
                n += 1
        except UnicodeDecodeError:
            continue
        if not content:
            raise RecordingError(f"recording {str(path)!r} is empty")
        return _Scan(enc, head, n), list(tail)
    raise RecordingError(f"{str(path)!r} is not {encoding} text (mapping.csv.encoding)")


class _DelimitedStream:
    """A CSV or ME7Logger file read in chunks of rows, with the whole-file reader's layout,
    checks, numbers and warnings (:func:`_parse_delimited`); the chunks carry the columns
    named in ``channels`` (None: all), the skeleton table lists them all."""

    def __init__(
        self,
        path: Path,
        scan: _Scan,
        lay: _Layout,
        head: _Header,
        time_source: str | None,
        source_format: str,
        chunk_samples: int,
        channels: Collection[str] | None = None,
    ) -> None:
        self.path = path
        self.encoding = scan.encoding
        self.lay = lay
        self.cols = head.cols
        self.chunk = max(1, int(chunk_samples))
        units = dict(head.units)
        self.table = TimeSeriesTable(
            time=np.zeros(0),
            channels={c: np.zeros(0) for c in self.cols},
            units=units,
            source_format=source_format,
            header=head.banner,
            descriptions=head.descriptions,
            path=str(path),
            ambiguous=head.ambiguous,
        )
        self.tname = _time_name(self.table, self.cols, time_source, path)
        self.tcol = self.cols.index(self.tname)
        self.checked = False  # the first pass is done
        self.rows = self.finite = 0
        del self.table.channels[self.tname]
        units.pop(self.tname, None)
        # the columns the chunks carry, by name and index: those asked for that the file
        # has (TimeSeriesTable.find), or every one; the others are split off, never parsed
        found = self.table.channels if channels is None else map(self.table.find, channels)
        self.read = {c: self.cols.index(c) for c in dict.fromkeys(found) if c is not None}

    def _rows(self) -> Iterator[tuple[list[str], bool]]:
        """Batches of data lines (checked), and at the end whether the last was dropped."""
        ncol = len(self.cols)
        delim = self.lay.delim
        pending: tuple[int, str, int] | None = None
        batch: list[str] = []
        for i, ln in enumerate(_iter_lines(self.path, self.encoding)):
            if i < self.lay.data_at or not ln.strip():
                continue
            if pending is not None:
                pi, pl, pc = pending
                if pc != ncol:
                    raise RecordingError(_bad_line_message(self.path, pi, pc, ncol))
                batch.append(pl)
                if len(batch) >= self.chunk:
                    yield batch, False
                    batch = []
            pending = (i, ln, _field_count(ln, delim))
        dropped = False
        if pending is not None:
            pi, pl, pc = pending
            if pc < ncol:
                if not self.checked:
                    self.table.warnings.append(_incomplete_warning(pi, pc, ncol))
                dropped = True
            elif pc != ncol:
                raise RecordingError(_bad_line_message(self.path, pi, pc, ncol))
            else:
                batch.append(pl)
        yield batch, dropped

    def _parsed(self, only_time: bool) -> Iterator[tuple[FloatArray, dict[str, FloatArray]]]:
        """Time and the channels read (:attr:`read`) of every row, the rows whose time does
        not increase dropped."""
        ncol = len(self.cols)
        read = {} if only_time else self.read
        usecols = [self.tcol, *read.values()]
        carry = -math.inf
        self.rows = self.finite = 0
        for batch, _ in self._rows():
            if not batch:
                continue
            values = _to_float_columns(batch, ncol, self.lay.delim, self.lay.decimal, usecols)
            t = values[self.tcol]
            finite = np.isfinite(t)
            pm = np.maximum.accumulate(np.concatenate([[carry], np.where(finite, t, -np.inf)]))
            keep = finite & (t > pm[:-1])
            carry = float(pm[-1])
            self.rows += int(t.size)
            self.finite += int(np.count_nonzero(finite))
            chans = {c: np.ascontiguousarray(values[j][keep]) for c, j in read.items()}
            yield np.ascontiguousarray(t[keep], dtype=np.float64), chans

    def stream(self) -> RecordingStream:
        """The first pass (time column only): checks, the sample count, span and period."""
        med = StepMedian()
        n = 0
        t_first = t_last = math.nan
        for t, _ in self._parsed(only_time=True):
            if t.size:
                if n == 0:
                    t_first = float(t[0])
                t_last = float(t[-1])
                n += int(t.size)
                med.add(t)
        if self.rows < 2:
            raise RecordingError(f"{str(self.path)!r} has fewer than two data rows")
        if self.finite == 0:
            raise _no_numbers(self.tname)
        if self.rows - n:
            self.table.warnings.append(_dropped(self.rows - n, self.tname))
        if n < 2:
            raise _too_few(self.tname)
        self.checked = True

        def source() -> Iterator[Chunk]:
            for t, chans in self._parsed(only_time=False):
                if t.size:
                    yield t, chans

        return RecordingStream(
            table=self.table,
            samples=n,
            t_first=t_first,
            t_last=t_last,
            period=med.median(),
            chunked=True,
            _source=source,
        )


@dataclass
class _SignalPass:
    """What the first pass over a CAN log learns of one signal."""

    raw: int = 0  # values decoded
    size: int = 0  # distinct times (a repeated time keeps its first value)
    first: float = math.nan
    last: float = math.nan
    prev: float = -math.inf
    value0: float = math.nan
    med: StepMedian = field(default_factory=StepMedian)
    pending: array.array[float] = field(default_factory=lambda: array.array("d"))

    def flush(self) -> None:
        if len(self.pending):
            self.med.add(np.frombuffer(self.pending, dtype=np.float64).copy())
            self.pending = array.array("d")


class _CanStream:
    """:func:`read_can` in two passes over the log, the second served in chunks of the base
    signal's samples: the same table, chunk by chunk (every signal's samples held only
    around the base samples not yet served). A log whose time stamps go back (per signal)
    is left to :func:`read_can` (None from :meth:`stream`)."""

    def __init__(
        self,
        path: Path,
        dbc: str | Path,
        required: Sequence[str],
        optional: Sequence[str],
        base: str | None,
        max_gap_samples: float,
        held: Collection[str],
        chunk_samples: int,
    ) -> None:
        self.plan = _CanPlan(path, dbc, required, optional)
        self.base = base or required[0]
        self.max_gap = max_gap_samples
        self.held = set(held)
        self.chunk = max(1, int(chunk_samples))

    def stream(self) -> RecordingStream | None:
        plan, base = self.plan, self.base
        info = {n: _SignalPass() for n in plan.taken}
        steps = StepMedian()  # of the base's time axis (relative, increasing)
        rels: array.array[float] = array.array("d")
        t0 = math.nan
        run_max = -math.inf
        kept = 0
        gen = plan.frames()
        for n, t, v in gen:
            si = info[n]
            if t < si.prev:
                gen.close()
                return None
            si.raw += 1
            if t > si.prev:
                si.size += 1
                if si.size == 1:
                    si.first, si.value0 = t, v
                si.last = t
                si.pending.append(t)
                if len(si.pending) >= 4096:
                    si.flush()
            si.prev = t
            if n == base:
                if math.isnan(t0):
                    t0 = t
                rel = t - t0
                if rel > run_max:
                    rels.append(rel)
                    if len(rels) >= 4096:
                        steps.add(np.frombuffer(rels, dtype=np.float64).copy())
                        rels = array.array("d")
                    run_max = rel
                    kept += 1
        for si in info.values():
            si.flush()
        steps.add(np.frombuffer(rels, dtype=np.float64).copy())
        plan.check({n: si.raw for n, si in info.items()})
        self.info = info
        self.t0 = t0
        names = [n for n in plan.taken if info[n].size]
        table = TimeSeriesTable(
            time=np.zeros(0),
            channels={n: np.zeros(0) for n in names},
            units=plan.units(names),
            source_format="can",
            header={"start_timestamp": repr(t0), "frames": str(plan.count), "dbc": str(plan.dbc)},
            path=str(plan.path),
            warnings=plan.warnings(),
        )
        dropped = info[base].raw - kept
        if dropped:
            table.warnings.append(_dropped(dropped, base))
        if kept < 2:
            raise _too_few(base)
        self.names = names
        return RecordingStream(
            table=table,
            samples=kept,
            t_first=0.0,
            t_last=run_max,
            period=steps.median(),
            chunked=True,
            _source=self._chunks,
        )

    def _chunks(self) -> Iterator[Chunk]:
        base, info, t0 = self.base, self.info, self.t0
        others = [n for n in self.names if n != base]
        bt, bv = array.array("d"), array.array("d")
        st = {n: array.array("d") for n in others}
        sv = {n: array.array("d") for n in others}
        seen = {n: 0 for n in others}  # distinct samples seen so far
        prev = {n: -math.inf for n in others}
        run_max = -math.inf

        def emit(final: bool) -> Iterator[Chunk]:
            nonlocal bt, bv, run_max
            tb_all = np.frombuffer(bt, dtype=np.float64)
            if tb_all.size == 0:
                return
            upto = math.inf
            if not final:
                for n in others:
                    if seen[n] < info[n].size:
                        upto = min(upto, st[n][-1] if len(st[n]) else -math.inf)
            r = tb_all.size if final else int(np.searchsorted(tb_all, upto, side="left"))
            if r == 0:
                return
            tb = tb_all[:r].copy()
            chans: dict[str, FloatArray] = {}
            for n in self.names:
                if n == base:
                    chans[n] = np.frombuffer(bv, dtype=np.float64)[:r].copy()
                    continue
                ts = np.frombuffer(st[n], dtype=np.float64)
                ys = np.frombuffer(sv[n], dtype=np.float64)
                chans[n] = _onto_window(info[n], n in self.held, self.max_gap, ts, ys, tb)
                cut = max(int(np.searchsorted(ts, tb[-1], side="right")) - 1, 0)
                if cut:
                    st[n], sv[n] = array.array("d", ts[cut:]), array.array("d", ys[cut:])
            bt, bv = array.array("d", tb_all[r:]), array.array("d", np.frombuffer(bv)[r:])
            rel = tb - t0
            pm = np.maximum.accumulate(np.concatenate([[run_max], rel]))
            keep = rel > pm[:-1]
            run_max = float(pm[-1])
            yield np.ascontiguousarray(rel[keep]), {k: v[keep] for k, v in chans.items()}

        for n, t, v in self.plan.frames():
            if n == base:
                bt.append(t)
                bv.append(v)
                if len(bt) >= self.chunk:
                    yield from emit(False)
            elif n in st and t > prev[n]:
                prev[n] = t
                st[n].append(t)
                sv[n].append(v)
                seen[n] += 1
        yield from emit(True)


def _onto_window(
    si: _SignalPass, hold: bool, max_gap: float, ts: FloatArray, ys: FloatArray, tb: FloatArray
) -> FloatArray:
    """:func:`resample_onto` at the base times ``tb`` from a window ``ts``/``ys`` of a
    signal's samples (its distinct times; the window holds the last sample at or before
    ``tb[0]`` and one after ``tb[-1]``, unless the signal ends first); ``si`` is the whole
    signal's first pass: the same values bit for bit."""
    if si.size == 0:
        return np.full(tb.shape, np.nan)
    if si.size == 1:
        return np.where(tb == si.first, si.value0, np.nan)
    if hold:
        i = np.searchsorted(ts, tb, side="right") - 1
        ok = (tb >= si.first) & (tb <= si.last)
        y = np.where(ok, ys[np.clip(i, 0, ts.size - 1)], np.nan)
    else:
        y = np.interp(tb, ts, ys, left=np.nan, right=np.nan)
    if ts.size >= 2:
        limit = max_gap * si.med.median() * (1.0 + 1e-9)
        j = np.searchsorted(ts, tb, side="right")
        inside = (tb >= si.first) & (tb < si.last)
        jj = np.clip(j, 1, ts.size - 1)
        with np.errstate(invalid="ignore"):
            in_gap = inside & (np.diff(ts)[jj - 1] > limit) & (tb != ts[jj - 1])
        y[in_gap] = np.nan
    return np.asarray(y, dtype=np.float64)


_MDF_FRAGMENT: Final[int] = 1 << 16
"""Bytes of an MDF file's records a streamed read takes at a time, each channel (64 KB: some
2 700 samples of a raster of three doubles; the data blocks are read in pieces of as many
bytes, :func:`_split_data_blocks`). With 4 MB, the arrays made of a piece (times, values,
their differences) held some 25 MB more from 10⁵ strokes on."""


def _split_data_blocks(mdf: Any, size: int) -> None:
    """Cut the uncompressed data blocks of an MDF 4 file into pieces of at most ``size``
    bytes, as asammdf reads them: the same bytes in the same order, read a piece at a time.

    asammdf reads a data block whole (an uncompressed one in pieces of 4 MB) before it cuts
    the fragments ``iter_get`` yields out of it, and a streamed read has one such block in
    hand for each channel it reads at once (four for a mapping of speed, air, torque and
    an extra): its peak grew by 4 MB a channel until a raster's records filled 4 MB (some
    10⁵ strokes of a 100 Hz raster of three doubles).

    Limits: this goes through asammdf's internals (``Group.data_blocks`` and
    ``DataBlockInfo`` of asammdf 8); where they differ nothing is cut (the same samples, a
    block read 4 MB at a time). Compressed blocks (``##DZ``, decompressed whole: 4 MB
    and less as asammdf and loggers write them), a block whose end asammdf trims
    (``block_limit``), the blocks of a column-stored group (with their invalidation blocks)
    and MDF 3 files are left as they are.
    """
    try:
        from asammdf.blocks.utils import DataBlockInfo
        from asammdf.blocks.v4_constants import DT_BLOCK

        groups = list(mdf._mdf.groups) if str(mdf.version) >= "4" else []
    except (ImportError, AttributeError):
        return
    for g in groups:
        try:
            if g.uses_ld:
                continue
            pieces: list[Any] = []
            for b in g.data_blocks:
                n = int(b.original_size or 0)
                if (
                    b.block_type != DT_BLOCK
                    or b.invalidation_block is not None
                    or b.block_limit is not None
                    or n <= size
                ):
                    pieces.append(b)
                    continue
                for a in range(0, n, size):
                    m = min(size, n - a)
                    pieces.append(
                        DataBlockInfo(
                            address=b.address + a,
                            block_type=DT_BLOCK,
                            original_size=m,
                            compressed_size=m,
                            param=0,
                            location=b.location,
                        )
                    )
        except (AttributeError, TypeError):
            continue
        g.data_blocks = pieces


class _MdfStream:
    """:func:`read_mdf` in two passes over the file's data blocks (asammdf's ``iter_get``),
    the second served in chunks of the base channel's samples: the same table, chunk by
    chunk. A file whose time stamps go back (per channel) is left to :func:`read_mdf`."""

    def __init__(
        self,
        path: Path,
        required: Sequence[str],
        optional: Sequence[str],
        base: str | None,
        max_gap_samples: float,
        held: Collection[str],
        chunk_samples: int,
    ) -> None:
        self.path = path
        self.required = list(required)
        self.optional = list(optional)
        self.base = base or (self.required[0] if self.required else None)
        self.max_gap = max_gap_samples
        self.held = set(held)
        self.chunk = max(1, int(chunk_samples))

    def _pieces(self, mdf: Any, n: str) -> Iterator[tuple[FloatArray, FloatArray, Any]]:
        group, index = _mdf_entry(mdf, n, self.path)
        # asammdf keeps the invalidation bits of every fragment that iter_get reads (only a
        # whole-channel get empties that cache): a byte a sample of the whole log for each
        # channel with invalidation bits, unless emptied after each fragment, as here (a
        # private attribute of asammdf 8: where it is not, nothing is emptied)
        cache = getattr(getattr(mdf, "_mdf", None), "_invalidation_cache", None)
        try:
            for sig in mdf.iter_get(n, group=group, index=index):
                t, y = _signal_arrays(n, sig, self.path)
                if isinstance(cache, dict):
                    cache.clear()
                yield t, y, sig
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(
                f"cannot read channel {short(n)} of {str(self.path)!r}: {_one_line(exc)}"
            ) from None

    @contextlib.contextmanager
    def _open(self, notes: list[str] | None = None) -> Iterator[Any]:
        with _open_mdf(self.path, notes) as mdf:
            with contextlib.suppress(Exception):
                mdf.configure(read_fragment_size=_MDF_FRAGMENT)
            _split_data_blocks(mdf, _MDF_FRAGMENT)
            yield mdf

    def stream(self) -> RecordingStream | None:
        p = self.path
        if not p.is_file():
            raise RecordingError(f"recording {str(p)!r} does not exist")
        notes: list[str] = []
        with self._open(notes) as mdf:
            names = list(mdf.channels_db)
            missing = [n for n in self.required if n not in mdf.channels_db]
            if missing:
                raise RecordingError(_missing_message(str(p), missing[0], "", names))
            taken = list(
                dict.fromkeys([*self.required, *(o for o in self.optional if o in mdf.channels_db)])
            )
            info = {n: _SignalPass() for n in taken}
            units: dict[str, str] = {}
            descriptions: dict[str, str] = {}
            base = self.base
            steps = StepMedian()
            run_max = -math.inf
            t_first = math.nan
            kept = rows = finite = 0
            for n in taken:
                si = info[n]
                for t, y, sig in self._pieces(mdf, n):
                    if n not in units:
                        units[n] = str(sig.unit or "")
                        if sig.comment:
                            descriptions[n] = str(sig.comment)
                    if t.size == 0:
                        continue
                    with np.errstate(invalid="ignore"):  # a damaged file's inf times
                        step = np.diff(np.concatenate([[si.prev], t]))
                    if np.any(step < 0):
                        return None
                    new = step > 0
                    if si.size == 0 and new.any():
                        first = int(np.argmax(new))
                        si.first, si.value0 = float(t[first]), float(y[first])
                    si.size += int(np.count_nonzero(new))
                    si.raw += int(t.size)
                    si.med.add(t[new])
                    si.last = float(t[-1])
                    si.prev = float(t[-1])
                    if n == base:
                        fin = np.isfinite(t)
                        pm = np.maximum.accumulate(
                            np.concatenate([[run_max], np.where(fin, t, -np.inf)])
                        )
                        keep = fin & (t > pm[:-1])
                        run_max = float(pm[-1])
                        rows += int(t.size)
                        finite += int(np.count_nonzero(fin))
                        if keep.any() and math.isnan(t_first):
                            t_first = float(t[keep][0])
                        kept += int(np.count_nonzero(keep))
                        steps.add(t[keep])
            for n in taken:
                units.setdefault(n, "")
            header = _mdf_header(mdf)
        if base is None or base not in info:
            raise RecordingError(f"no base channel to resample {str(p)!r} onto")
        if info[base].raw < 2:
            raise RecordingError(f"channel {short(base)} of {str(p)!r} has fewer than two samples")
        table = TimeSeriesTable(
            time=np.zeros(0),
            channels={n: np.zeros(0) for n in taken},
            units=units,
            source_format="mdf",
            header=header,
            descriptions=descriptions,
            path=str(p),
            warnings=_mdf_notes(notes),
        )
        if finite == 0:
            raise _no_numbers(base)
        if rows - kept:
            table.warnings.append(_dropped(rows - kept, base))
        if kept < 2:
            raise _too_few(base)
        self.info, self.taken = info, taken
        return RecordingStream(
            table=table,
            samples=kept,
            t_first=t_first,
            t_last=run_max,
            period=steps.median(),
            chunked=True,
            _source=self._chunks,
        )

    def _chunks(self) -> Iterator[Chunk]:
        base = self.base
        assert base is not None
        info = self.info
        with self._open() as mdf:
            others = [n for n in self.taken if n != base]
            its = {n: self._pieces(mdf, n) for n in others}
            st = {n: np.zeros(0) for n in others}
            sv = {n: np.zeros(0) for n in others}
            prev = {n: -math.inf for n in others}
            done = {n: False for n in others}
            run_max = -math.inf

            def fill(n: str, upto: float) -> None:
                # read channel n until a sample lies after `upto` (or it ends)
                while not done[n] and (st[n].size == 0 or st[n][-1] <= upto):
                    got = next(its[n], None)
                    if got is None:
                        done[n] = True
                        break
                    t, y, _ = got
                    with np.errstate(invalid="ignore"):
                        new = np.diff(np.concatenate([[prev[n]], t])) > 0
                    if t.size:
                        prev[n] = float(t[-1])
                    st[n] = np.concatenate([st[n], t[new]])
                    sv[n] = np.concatenate([sv[n], y[new]])

            for tb_all, yb_all, _ in self._pieces(mdf, base):
                for a in range(0, tb_all.size, self.chunk):
                    tb = tb_all[a : a + self.chunk]
                    chans: dict[str, FloatArray] = {}
                    for n in self.taken:
                        if n == base:
                            chans[n] = np.array(yb_all[a : a + self.chunk])
                            continue
                        fill(n, float(tb[-1]))
                        chans[n] = _onto_window(
                            info[n], n in self.held, self.max_gap, st[n], sv[n], tb
                        )
                        cut = max(int(np.searchsorted(st[n], tb[-1], side="right")) - 1, 0)
                        if cut:
                            st[n], sv[n] = st[n][cut:].copy(), sv[n][cut:].copy()
                    fin = np.isfinite(tb)
                    pm = np.maximum.accumulate(
                        np.concatenate([[run_max], np.where(fin, tb, -np.inf)])
                    )
                    keep = fin & (tb > pm[:-1])
                    run_max = float(pm[-1])
                    yield (
                        np.ascontiguousarray(tb[keep], dtype=np.float64),
                        {k: np.ascontiguousarray(v[keep]) for k, v in chans.items()},
                    )


def _delimited_stream(
    path: Path,
    csv: CsvSection,
    time_source: str | None,
    source_format: str,
    chunk_samples: int,
    channels: Collection[str] | None,
) -> RecordingStream | None:
    """The streamed reader of a CSV / ME7Logger file (None: its layout is not in its first
    lines, read it whole); the chunks carry ``channels`` (None: every column)."""
    scan, tail = _scan(path, csv.encoding)
    lines = scan.head + tail
    try:
        lay = _layout(lines, csv.header_row, csv.delimiter)
    except RecordingError as exc:
        if scan.lines > _HEAD_LINES:
            return None
        raise RecordingError(f"{str(path)!r}: {exc}") from None
    if scan.lines > _HEAD_LINES and not any(ln.strip() for ln in scan.head[lay.data_at + 1 :]):
        return None
    if source_format == "me7logger" and not _ME7_BANNER.search("\n".join(scan.head)[:8192]):
        raise RecordingError(f"{str(path)!r} is not an ME7Logger log (no 'ME7-Logger' banner)")
    if source_format == "me7logger" and len(lay.meta_rows) < 2:
        raise RecordingError(
            f"{str(path)!r} is not an ME7Logger log "
            "(no units and descriptions rows under the names)"
        )
    head = _header_of(lines, lay)
    rs = _DelimitedStream(
        path, scan, lay, head, time_source, source_format, chunk_samples, channels
    )
    del scan, tail, lines  # up to _HEAD_LINES lines, not to be held through the passes
    return rs.stream()


def _stream_channels(mapping: ImportMapping) -> tuple[list[str], list[str], set[str]]:
    """The channels a streamed reader reads: required (the mapped quantities), optional (the
    extras), and those sampled by holding the last value."""
    required = list(dict.fromkeys(mapping.sources().values()))
    optional = [c for c in mapping.extra.channels if c not in required]
    held = {q.source for q in mapping.optional().values() if q.sample == "hold"}
    if mapping.extra.sample == "hold":
        held |= set(optional)
    return required, optional, held


def open_recording(
    path: str | Path,
    mapping: ImportMapping,
    dbc: str | Path | None = None,
    *,
    fmt: Format | None = None,
    chunk_samples: int = CHUNK_SAMPLES,
    mapped: bool = False,
) -> RecordingStream:
    """A recording as a stream of sample chunks: CSV and ME7Logger files are read from the
    file chunk by chunk (two passes: the time column first, for the checks, the span and
    the median period; then every column), CAN logs with a DBC and MDF files likewise (the
    signals' time steps first, then the frames or data blocks; a log whose time stamps go
    back is read whole by :func:`read_recording`, which sorts them, and served in chunks).

    With ``mapped`` the chunks of a CSV or ME7Logger file carry only the channels the
    mapping names (speed, air, torque, the optional quantities, the extras), as those of
    MDF files and CAN logs always do: the other columns are split off but never turned into
    numbers (an ME7Logger log has some 45 columns, an import needs 9). The skeleton
    :attr:`RecordingStream.table` lists every column either way.

    Raises
    ------
    RecordingError
        As :func:`read_recording`, one line, before any chunk is served.
    """
    kind = fmt or detect_format(path, mapping.format)
    p = Path(path)
    if kind in ("me7logger", "csv"):
        if not p.is_file():
            raise RecordingError(f"recording {str(p)!r} does not exist")
        if kind == "me7logger":
            cfg = mapping.csv if mapping.csv is not None else CsvSection(encoding="latin-1")
            enc = "latin-1" if cfg.encoding == "auto" else cfg.encoding
            cfg = cfg.model_copy(update={"encoding": enc})
            tsrc: str | None = mapping.time.source or "TimeStamp"
        else:
            cfg = mapping.csv or CsvSection()
            tsrc = mapping.time.source
        req, opt, _ = _stream_channels(mapping)
        got = _delimited_stream(p, cfg, tsrc, kind, chunk_samples, [*req, *opt] if mapped else None)
        if got is not None:
            return got
    if kind == "mdf":
        req, opt, hold = _stream_channels(mapping)
        mdf_stream = _MdfStream(
            p,
            req,
            opt,
            mapping.speed.source,
            mapping.resample.max_gap_samples,
            hold,
            chunk_samples,
        ).stream()
        if mdf_stream is not None:
            return mdf_stream
    db = dbc if dbc is not None else mapping.can.dbc
    if kind == "can" and db is not None:
        required, optional, held = _stream_channels(mapping)
        can_stream = _CanStream(
            p,
            db,
            required,
            optional,
            mapping.speed.source,
            mapping.resample.max_gap_samples,
            held,
            chunk_samples,
        ).stream()
        if can_stream is not None:
            return can_stream
    return RecordingStream.of_table(read_recording(p, mapping, dbc, fmt=kind), chunk_samples)
