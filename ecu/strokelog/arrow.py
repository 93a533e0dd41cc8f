"""pyarrow for stroke logs (the ``tables`` extra): its allocator, and numpy arrays to and
from Arrow arrays without pandas.

pyarrow's own numpy conversions (``pa.array(ndarray)``, ``Array.to_numpy``, even zero-copy)
import pandas when it is installed: 45 MB of resident memory in a process that needs none
of it (a streamed import, replay or identification). :func:`arrow_array` and
:func:`numpy_array` go through the Arrow buffers instead: the same arrays, value for value,
for the types a stroke log holds.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecu.extras import require

__all__ = ["arrow_array", "arrow_numeric", "load_pyarrow", "numpy_array", "system_allocator"]


def system_allocator() -> None:
    """Have Arrow allocate with the C library's ``malloc`` once it is loaded
    (``ARROW_DEFAULT_MEMORY_POOL=system``), unless pyarrow is loaded already or the
    environment says otherwise (the variable stays for the processes started later).

    Arrow's default allocator, mimalloc, keeps the pages that the Parquet writer's page and
    compression buffers (of many sizes) went through: writing a million strokes of twelve
    columns took 27 MB with it against 8 MB with ``malloc``, and 11 against 5 for 25 000
    strokes. Call it before anything that may import pyarrow (asammdf imports pandas, which
    imports it). Limit: once pyarrow is loaded, its allocator stays.
    """
    if "pyarrow" not in sys.modules:
        os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")


def load_pyarrow() -> ModuleType:
    """``pyarrow``, with ``pyarrow.parquet`` loaded, after :func:`system_allocator`.

    Raises
    ------
    ecu.extras.MissingExtraError
        pyarrow is not installed (the ``tables`` extra).
    """
    system_allocator()
    require("pyarrow.parquet", "tables", "a stroke log (Parquet)")
    return require("pyarrow", "tables", "a stroke log (Parquet)")


def arrow_array(values: NDArray[Any]) -> Any:
    """A 1-D numpy array of numbers or booleans as a ``pyarrow.Array`` (no nulls; NaN stays
    a value), without pyarrow's numpy converter: what ``pyarrow.array(values)`` gives.

    Raises
    ------
    TypeError
        Not a 1-D array of booleans, integers or floats.
    """
    pa = load_pyarrow()
    x = np.ascontiguousarray(values)
    if x.ndim != 1 or x.dtype.kind not in "biuf":
        raise TypeError(f"not a 1-D numeric array ({x.dtype}, {x.ndim}-D)")
    if not x.dtype.isnative:  # (a big-endian array: Arrow's buffers are native)
        x = x.astype(x.dtype.newbyteorder("="))
    if x.dtype.kind == "b":
        bits = np.packbits(x, bitorder="little")  # Arrow's validity-style bit order
        return pa.Array.from_buffers(pa.bool_(), x.size, [None, pa.py_buffer(bits)])
    return pa.Array.from_buffers(pa.from_numpy_dtype(x.dtype), x.size, [None, pa.py_buffer(x)])


def numpy_array(column: Any, dtype: Any = np.float64) -> NDArray[Any]:
    """A ``pyarrow.Array`` of numbers or booleans as a numpy array of ``dtype`` (a copy),
    without pyarrow's numpy converter: what ``np.asarray(column.to_numpy(False), dtype)``
    gives. Missing values (a foreign file's; ours have none) become NaN in a float array
    and False in a boolean one.

    Raises
    ------
    TypeError
        Not a numeric or boolean column.
    ValueError
        Missing values in a column read as integers.
    """
    pa = load_pyarrow()
    t = column.type
    n, off = len(column), column.offset
    bufs = column.buffers()
    if pa.types.is_boolean(t):
        raw = (
            np.frombuffer(bufs[1], dtype=np.uint8) if bufs[1] is not None else np.zeros(0, np.uint8)
        )
        values = np.unpackbits(raw, count=off + n, bitorder="little")[off:].astype(np.bool_)
    elif pa.types.is_integer(t) or pa.types.is_floating(t):
        np_type = np.dtype(t.to_pandas_dtype())  # a type mapping only: pandas is not imported
        values = np.frombuffer(bufs[1], dtype=np_type, count=n, offset=off * np_type.itemsize)
    else:
        raise TypeError(f"is not numeric ({t})")
    out = np.array(values, dtype=dtype)
    if column.null_count:
        bits = np.frombuffer(bufs[0], dtype=np.uint8)
        missing = ~np.unpackbits(bits, count=off + n, bitorder="little")[off:].astype(np.bool_)
        if out.dtype.kind == "f":
            out[missing] = np.nan
        elif out.dtype.kind == "b":
            out[missing] = False
        else:
            raise ValueError("has missing values")
    return out


def arrow_numeric(arrow_type: Any) -> bool:
    """An Arrow type of numbers or booleans."""
    pa = load_pyarrow()
    return bool(
        pa.types.is_floating(arrow_type)
        or pa.types.is_integer(arrow_type)
        or pa.types.is_boolean(arrow_type)
    )
