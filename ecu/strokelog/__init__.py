"""The stroke log: one row per crank event, the format ``hil import`` writes and ``hil
replay``, ``hil fleet`` and ``ecu identify`` read (docs/reference/mapping.md).

Columns: ``k``, ``t_s``, ``segment``, ``valid``, ``rpm``, ``air_mg``, ``torque_nm``
(:data:`COLUMNS`), the optional ``throttle``, ``pedal``, ``gear``, ``spark``
(:data:`OPTIONAL_QUANTITIES`) and every extra channel under its log name. A Parquet file
carries the cylinder count, the source format and the units in a JSON header in its schema
metadata (key :data:`METADATA_KEY`) and is written atomically (a temporary file beside the
target, then ``os.replace``: :func:`ecu.io.write_with`).

- :mod:`~ecu.strokelog.schema`: the columns, their types, the header's key, the physical
  ranges of a stroke's quantities.
- :mod:`~ecu.strokelog.log`: :class:`StrokeLog` (the one in-memory form) and
  :class:`StrokeLogWriter` (piece by piece, the same file however the strokes are cut).
- :mod:`~ecu.strokelog.reader`: :class:`StrokeLogFile` (header, columns whole or in
  batches) and :func:`read_strokelog`.
- :mod:`~ecu.strokelog.arrow`: pyarrow (the ``tables`` extra) without pandas.

The layers rule that ``ecu`` never imports ``hil``: the format lives here, and ``hil`` uses
it.

Examples
--------
>>> import pathlib, tempfile
>>> import numpy as np
>>> from ecu.strokelog import StrokeLog, read_strokelog
>>> log = StrokeLog.from_arrays(np.full(4, 300.0), np.full(4, 120.0), name="flat")
>>> with tempfile.TemporaryDirectory() as tmp:
...     log.write_parquet(pathlib.Path(tmp) / "flat.parquet")
...     back = read_strokelog(pathlib.Path(tmp) / "flat.parquet")
>>> len(back), back.cylinders, back.torque_nm.tolist()
(4, 4, [120.0, 120.0, 120.0, 120.0])
"""

from ecu.strokelog.arrow import arrow_array, load_pyarrow, numpy_array, system_allocator
from ecu.strokelog.log import ROW_GROUP_STROKES, StrokeLog, StrokeLogWriter
from ecu.strokelog.reader import BATCH_STROKES, StrokeLogFile, carried_columns, read_strokelog
from ecu.strokelog.schema import (
    COLUMNS,
    DTYPES,
    METADATA_KEY,
    OPTIONAL_QUANTITIES,
    PLAUSIBLE,
    PhysicalRanges,
    StrokeLogError,
)

__all__ = [
    "BATCH_STROKES",
    "COLUMNS",
    "DTYPES",
    "METADATA_KEY",
    "OPTIONAL_QUANTITIES",
    "PLAUSIBLE",
    "ROW_GROUP_STROKES",
    "PhysicalRanges",
    "StrokeLog",
    "StrokeLogError",
    "StrokeLogFile",
    "StrokeLogWriter",
    "arrow_array",
    "carried_columns",
    "load_pyarrow",
    "numpy_array",
    "read_strokelog",
    "system_allocator",
]
