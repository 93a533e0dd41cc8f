"""Time-based engine recordings resampled onto crank events (``hil import``).

- :mod:`~hil.recording.mapping`: the import mapping (TOML or a preset, ``mapping.<key>``
  overrides).
- :mod:`~hil.recording.readers`: ME7Logger CSV, any CSV, ASAM MDF, CAN logs with a DBC →
  :class:`TimeSeriesTable`.
- :mod:`~hil.recording.resample`: crank-angle resampling → :class:`StrokeLog`, also over
  chunks of samples (:class:`StreamResampler`: the same strokes bit for bit);
  :mod:`~hil.recording.sampling`: a signal's values on the crank segments.
- :mod:`~hil.recording.plausibility`: the physical ranges of speed, air and torque (a
  sample outside is corrupt: its strokes are invalid, and counted).
- :mod:`~hil.recording.importer`: :func:`import_recording` (in memory) and
  :func:`import_to_parquet` (streamed, bounded memory, the same file byte for byte).
- :mod:`~hil.recording.strokelog`: the stroke log (Parquet) and :class:`ImportSummary`.

>>> from hil.recording import import_recording, load_mapping
>>> log, summary = import_recording("drive.csv", load_mapping("me7logger"))  # doctest: +SKIP
>>> log.write_parquet("drive.parquet")  # doctest: +SKIP
"""

from hil.recording.importer import (
    ImportStream,
    check_units,
    exact_median,
    import_recording,
    import_to_parquet,
    summarise,
)
from hil.recording.mapping import PRESETS, ImportMapping, build_mapping, load_mapping
from hil.recording.readers import (
    RecordingError,
    RecordingStream,
    TimeSeriesTable,
    detect_format,
    open_recording,
    read_can,
    read_csv,
    read_mdf,
    read_me7logger,
    read_recording,
)
from hil.recording.resample import ResampleStats, StreamResampler, resample
from hil.recording.strokelog import (
    ImportSummary,
    StrokeLog,
    StrokeLogWriter,
    StrokeRate,
    read_strokelog,
)

__all__ = [
    "PRESETS",
    "ImportMapping",
    "ImportStream",
    "ImportSummary",
    "RecordingError",
    "RecordingStream",
    "ResampleStats",
    "StreamResampler",
    "StrokeLog",
    "StrokeLogWriter",
    "StrokeRate",
    "TimeSeriesTable",
    "build_mapping",
    "check_units",
    "detect_format",
    "exact_median",
    "import_recording",
    "import_to_parquet",
    "load_mapping",
    "open_recording",
    "read_can",
    "read_csv",
    "read_mdf",
    "read_me7logger",
    "read_recording",
    "read_strokelog",
    "resample",
    "summarise",
]
