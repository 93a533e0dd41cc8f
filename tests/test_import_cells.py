"""The cells of a delimited recording read as numbers without pandas, as the readers' former
engine (pandas' C parser) read them: the same doubles, the same missing values."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest

from hil.recording.formats.cells import to_float_columns

CELLS = [
    "1.5", " 1.5", "1.5  ", "-0.25", "+3", ".5", "5.", "1e5", "1E+05", "-2.5e-3", "007",
    "123456789012345", "0.1", "2.675", "", "  ", "nan", "NaN", "-nan", "inf", "-inf",
    "OK", "ERR", "1_000", "0x10", "1.5x", "1 5", "--1", "1e", "e5", ".", "True",
]  # fmt: skip

INFINITE = {
    "Inf": np.inf,
    "+inf": np.inf,
    "-Infinity": -np.inf,
    "INFINITY": np.inf,
    "1e999": np.nan,
}
"""Cells pandas read by their column: ``Inf`` was NaN among numbers and infinite among text,
``1e999`` the other way round (and so by the chunk, in a streamed read); here the cell
alone decides."""


def _former(lines: list[str], ncol: int, delim: str, decimal: str) -> list[np.ndarray]:
    """What the readers did before (with pandas)."""
    frame = pd.read_csv(
        io.BytesIO("\n".join(lines).encode("utf-8")),
        encoding="utf-8",
        sep=delim,
        header=None,
        names=list(range(ncol)),
        skipinitialspace=True,
        decimal=decimal,
        na_values=["", "nan", "NaN", "-nan", "inf", "-inf"],
        keep_default_na=False,
        engine="c",
        low_memory=False,
    )
    cols = []
    for j in range(ncol):
        c = frame[j]
        if c.dtype.kind not in "biuf":
            s = c.astype(str).str.strip()
            if decimal != ".":
                s = s.str.replace(decimal, ".", regex=False)
            c = pd.to_numeric(s, errors="coerce")
        cols.append(np.asarray(c, dtype=np.float64))
    return cols


def _same(lines: list[str], ncol: int, delim: str = ",", decimal: str = ".") -> None:
    ref = _former(lines, ncol, delim, decimal)
    got = to_float_columns(lines, ncol, delim, decimal)
    for j in range(ncol):
        assert np.array_equal(got[j], ref[j], equal_nan=True), (j, got[j], ref[j])
        assert not np.any(np.signbit(got[j]) ^ np.signbit(ref[j]))


def test_numbers_blanks_and_text_read_as_pandas_read_them() -> None:
    # each cell alone in a numeric column (pandas' fast path) and among text (its slow one)
    lines = [f"{c},{c},{i}" for i, c in enumerate(CELLS)]
    _same(lines, 3)
    for c in CELLS:
        _same([f"{c},1", "2,3"], 2)


def test_random_logger_numbers_are_the_same_doubles() -> None:
    rng = np.random.default_rng(3)
    digits = rng.integers(1, 16, 4000)
    mant = [str(int(rng.integers(1, 10**d))) for d in digits]
    shift = rng.integers(-9, 10, 4000)
    cells = [
        (m[:k] + "." + m[k:] if 0 < (k := len(m) + s) < len(m) else f"{m}e{s}")
        for m, s in zip(mant, shift.tolist(), strict=True)
    ]
    lines = [f"{a},{'-' + a if i % 3 else a},{i * 0.001:.3f}" for i, a in enumerate(cells)]
    _same(lines, 3)


@pytest.mark.parametrize("quoted", [False, True])
def test_decimal_commas_and_quotes(quoted: bool) -> None:
    q = '"' if quoted else ""
    lines = [f"{q}1,5{q};2;OK", "3,25;-0,5;ERR", f"{q}7{q};1.5; 4,0", ";;"]
    _same(lines, 3, ";", ",")


def test_infinities_are_read_by_the_cell_alone() -> None:
    for cell, value in INFINITE.items():
        for lines in ([f"{cell},1", "2,3"], [f"{cell},1", "OK,3"]):
            got = to_float_columns(lines, 2, ",", ".")[0][0]
            assert got == value or (np.isnan(value) and np.isnan(got)), (cell, lines)
