"""Time-based engine recordings resampled onto crank events (``hil import``).

- :mod:`~hil.recording.mapping`: the import mapping (TOML or a preset, ``mapping.<key>``
  overrides).
- :mod:`~hil.recording.readers`: ME7Logger CSV, any CSV, ASAM MDF, CAN logs with a DBC →
  :class:`TimeSeriesTable`.
- :mod:`~hil.recording.resample`: crank-angle resampling → :class:`StrokeLog`.
- :mod:`~hil.recording.strokelog`: the stroke log (Parquet) and :class:`ImportSummary`.

>>> from hil.recording import import_recording, load_mapping
>>> log, summary = import_recording("drive.csv", load_mapping("me7logger"))  # doctest: +SKIP
>>> log.write_parquet("drive.parquet")  # doctest: +SKIP
"""

from hil.recording.importer import check_units, import_recording, summarise
from hil.recording.mapping import PRESETS, ImportMapping, build_mapping, load_mapping
from hil.recording.readers import (
    RecordingError,
    TimeSeriesTable,
    detect_format,
    read_can,
    read_csv,
    read_mdf,
    read_me7logger,
    read_recording,
)
from hil.recording.resample import ResampleStats, resample
from hil.recording.strokelog import ImportSummary, StrokeLog, StrokeRate, read_strokelog

__all__ = [
    "PRESETS",
    "ImportMapping",
    "ImportSummary",
    "RecordingError",
    "ResampleStats",
    "StrokeLog",
    "StrokeRate",
    "TimeSeriesTable",
    "build_mapping",
    "check_units",
    "detect_format",
    "import_recording",
    "load_mapping",
    "read_can",
    "read_csv",
    "read_mdf",
    "read_me7logger",
    "read_recording",
    "read_strokelog",
    "resample",
    "summarise",
]
