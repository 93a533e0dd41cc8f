"""The limits of a run that the command line and the configuration both check."""

from __future__ import annotations

MAX_STROKES = 10_000_000
"""Largest stroke count of a run or a stroke setting (10⁷ strokes: 55 h at 1500 rpm). The
per-stroke series of a run cost about 0.12 kB a stroke in ``hil simulate`` (1.2 GB at the cap)
and 0.42 kB in ``hil bench`` (4 GB)."""
