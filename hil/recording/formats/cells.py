"""A cell of a delimited recording as a number, and the columns of its data lines as float64
arrays (the CSV and ME7Logger readers, whole and streamed), without pandas."""

from __future__ import annotations

import contextlib
import csv as _csv
import math
import operator
import re
from collections.abc import Iterable, Iterator, Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from ecu.errors import one_line
from hil.recording.table import RecordingError

__all__ = ["cell_value", "csv_errors", "to_float_columns"]

FloatArray = NDArray[np.float64]


@contextlib.contextmanager
def csv_errors() -> Iterator[None]:
    """The csv module's errors (a field over its limit of 131 072 characters, a NUL) as
    one line."""
    try:
        yield
    except _csv.Error as exc:
        raise RecordingError(f"a line that is not CSV text: {one_line(exc)}") from None


_PARSE_ROWS: Final[int] = 4096
"""Rows turned into numbers at a time by :func:`to_float_columns` (the whole-file reader's
rows; a streamed chunk is fewer): the cells of the columns read are Python strings while
they are parsed, some 60 bytes each (4096 rows of 45 columns: 11 MB)."""

_NA_CELLS: Final[frozenset[str]] = frozenset({"", "nan", "NaN", "-nan", "inf", "-inf"})
"""Cells that are missing values (``inf`` and ``-inf`` written out are a logger's "no
value", as the readers always took them; ``Inf``, ``+inf``, ``infinity`` … are infinite)."""

_INFINITY = re.compile(r"[+-]?inf(inity)?", re.IGNORECASE)


def cell_value(cell: str, decimal: str) -> float:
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
    """:func:`cell_value` of every cell of a column. With ``plain`` (the cells are ASCII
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
                v[i] = cell_value(cells[i], decimal)
            return v
    return np.array([cell_value(c, decimal) for c in cells], dtype=np.float64)


def to_float_columns(
    data_lines: Sequence[str],
    ncol: int,
    delim: str,
    decimal: str,
    usecols: Sequence[int] | None = None,
) -> dict[int, FloatArray]:
    """The columns ``usecols`` (None: all ``ncol``) of data lines as float64, by index (text
    and missing cells NaN: :func:`cell_value`). The lines are split by the :mod:`csv`
    module, :data:`_PARSE_ROWS` at a time, keeping only the cells of the columns asked for:
    memory in proportion to those, never to the whole line."""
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
        with csv_errors():
            cells: list[Sequence[str]] = (
                [list(rows)] if len(cols) == 1 else list(zip(*rows, strict=True))
            )
        for j, column in zip(cols, cells, strict=True):
            parts[j].append(_column_values(column, decimal, plain))
    return {
        j: (np.concatenate(p) if len(p) > 1 else p[0]) if p else np.zeros(0)
        for j, p in parts.items()
    }
