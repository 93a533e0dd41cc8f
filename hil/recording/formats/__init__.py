"""The readers of time-based recordings, one module per format (as python-can's ``can.io``):
each reads a file whole into a :class:`~hil.recording.table.TimeSeriesTable` and in chunks
of samples as a :class:`~hil.recording.table.RecordingStream` (bounded memory, the same
samples), which the one crank-angle resampler (:mod:`hil.recording.resample`) takes.

- :mod:`~hil.recording.formats.detect`: the format from the suffix, checked against the
  content.
- :mod:`~hil.recording.formats.delimited`: any CSV (:mod:`~hil.recording.formats.text`:
  its layout; :mod:`~hil.recording.formats.cells`: its cells as numbers).
- :mod:`~hil.recording.formats.me7logger`: ME7Logger CSV.
- :mod:`~hil.recording.formats.mdf`: ASAM MDF through asammdf (the ``mdf`` extra).
- :mod:`~hil.recording.formats.can_dbc`: CAN logs that python-can reads, with a DBC.
- :mod:`~hil.recording.formats.dispatch`: :func:`read_recording` and
  :func:`open_recording`, the reader the format needs.

Bad input raises :class:`~hil.recording.table.RecordingError` with one line, never a
traceback.
"""
