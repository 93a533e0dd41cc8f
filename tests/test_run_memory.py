"""Memory of long runs: the per-stroke series are numpy columns, so a run's memory grows by
a bounded number of bytes per stroke (tracemalloc's peak, no wall clock)."""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable

import numpy as np
import pytest

import hil.simulation as simulate_module
from ecu.columns import StrokeCodes, StrokeColumns
from hil.config import load_config
from hil.simulation import run_loop, simulate

SHORT, LONG = 1500, 4500


def _peak_bytes_per_stroke(run: Callable[[int], object]) -> float:
    """The growth of tracemalloc's peak from SHORT to LONG strokes, per stroke."""
    peaks = []
    for n in (SHORT, LONG):
        tracemalloc.start()
        try:
            run(n)
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
    return (peaks[1] - peaks[0]) / (LONG - SHORT)


@pytest.fixture()
def small_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    """Chunks of 500 strokes: the buffers are full at both lengths measured."""
    monkeypatch.setattr(simulate_module, "CHUNK_STROKES", 500)


def test_the_closed_loop_keeps_numpy_columns_not_python_floats(small_chunks: None) -> None:
    """Seven series of one run: 5 × 8 bytes of floats, 8 of the mode, 1 of the limit flag,
    and the reference ahead (8): 57 bytes a stroke (Python lists took ~290)."""
    cfg = load_config()
    per_stroke = _peak_bytes_per_stroke(lambda n: run_loop(cfg, np.full(n, 100.0)))
    assert per_stroke < 80, per_stroke


def test_hil_simulate_grows_by_a_bounded_cost_per_stroke(small_chunks: None) -> None:
    """Two runs (with and without the observer) and their figures: ~115 bytes a stroke
    (it was ~350, 0.42 kB of RSS)."""
    cfg = load_config()
    per_stroke = _peak_bytes_per_stroke(lambda n: simulate(cfg, n))
    assert per_stroke < 160, per_stroke


def test_chunked_columns_are_the_values_appended(
    small_chunks: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same series with or without chunks, and on a stop in the middle of a chunk."""
    cfg = load_config(overrides=["spark.enabled=true", "scenario.kind=gearshift"])
    ref = np.linspace(80.0, 140.0, 1700)
    a = run_loop(cfg, ref)
    monkeypatch.setattr(simulate_module, "CHUNK_STROKES", 10_000)  # one chunk
    b = run_loop(cfg, ref)
    stopped = run_loop(cfg, ref, on_stroke=lambda done: done >= 1234)
    for name in ("torque", "air", "feedforward", "disturbance", "equivalent_input", "mode",
                 "limited", "spark_efficiency", "air_reference", "spark_limited"):  # fmt: skip
        x, y, z = (getattr(t, name) for t in (a, b, stopped))
        assert x.dtype == y.dtype and np.array_equal(x, y), name
        assert len(z) == 1234 and np.array_equal(z, x[:1234]), name
    assert a.mode.dtype == np.int_ and a.limited.dtype == np.bool_


def test_stroke_columns_grow_and_stroke_codes_are_a_mapping() -> None:
    cols = StrokeColumns({"x": float, "k": int}, capacity=3)
    for k in range(10):
        cols.buffers["x"].append(k / 2)
        cols.buffers["k"].append(k)
        if k % 4 == 3:
            cols.flush()
    out = cols.arrays()
    assert out["x"].tolist() == [k / 2 for k in range(10)] and out["k"].dtype == np.int_
    codes = StrokeCodes(capacity=2)
    codes[5], codes[1] = 3, 0
    assert dict(codes) == {1: 0, 5: 3} and codes.get(2) is None and len(codes) == 2
    with pytest.raises(ValueError):
        codes[3] = 200
