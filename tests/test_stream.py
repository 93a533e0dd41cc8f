"""Streaming replay (hil.stream): the same result for any chunking, bit for bit, and the
per-stroke observer (the oracle of tests/test_replay_oracle.py) to rounding, on every kind
of log."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil import replay as rp
from hil import stream as st
from hil.config import load_config
from hil.recording import StrokeLog, import_recording, load_mapping
from hil.replay import ReplayError
from tests.test_replay_oracle import TOL_MG, oracle

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
CAN_LOGS = [
    DATA / "mvem_gearshift.blf",
    DATA / "mvem_faults.csv",
    DATA / "dem_nominal_sine.log",
    DATA / "mvem_throttle_step.asc",
]
REAL = sorted((DATA / "real").glob("*.csv"))
ME7 = ROOT / "configs" / "me7-audi-2.7t.toml"


def _stream(source_factory, cfg, chunk: int):  # type: ignore[no-untyped-def]
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def sink(c: st.StrokeChunk, r: st.ChunkResult) -> None:
        assert len(c) <= chunk
        parts.append((c.k, r.disturbance, r.equivalent_input, r.air_delayed))

    report = st.replay_source(source_factory(chunk), [cfg], sinks=[sink])[0]
    k, d, v, u = (np.concatenate([p[i] for p in parts]) for i in range(4))
    return report, k, d, v, u


def _same_for_every_chunking(source_factory, cfg, chunks):  # type: ignore[no-untyped-def]
    whole = _stream(source_factory, cfg, 10**9)
    for chunk in chunks:
        part = _stream(source_factory, cfg, chunk)
        for a, b in zip(part[1:], whole[1:], strict=True):
            assert np.array_equal(a, b, equal_nan=True), chunk
        assert {**part[0].to_json(), "chunks": 0} == {**whole[0].to_json(), "chunks": 0}
        assert part[0].chunks == math.ceil(whole[0].strokes / chunk)
    return whole


def _agrees_with_the_oracle(whole, cfg, series: rp.StrokeSeries) -> None:  # type: ignore[no-untyped-def]
    """The streamed series and figures are the per-stroke observer's (to rounding)."""
    report, k, d, v, u = whole
    ref = oracle(cfg, series.torque, series.air)
    assert np.array_equal(k, series.k)
    for new, old in ((d, ref.disturbance), (v, ref.equivalent_input), (u, ref.air_delayed)):
        assert np.array_equal(np.isnan(new), np.isnan(old))
        assert np.nanmax(np.abs(new - old)) < TOL_MG
    assert report.strokes == series.k.size and report.observer_restarts == ref.restarts
    assert report.frames_rejected == series.frames_rejected
    assert (report.segments, report.strokes_invalid) == (series.segments, series.strokes_invalid)
    assert report.missing_torque_strokes == np.count_nonzero(~np.isfinite(series.torque))
    assert report.missing_air_strokes == np.count_nonzero(~np.isfinite(series.air))
    assert (report.supervision, report.assembly) == (series.supervision, series.assembly)
    for key in ("rms_disturbance_mg", "max_disturbance_mg", "rms_equivalent_input_error_mg"):
        assert getattr(report, key) == pytest.approx(getattr(ref, key), abs=TOL_MG, rel=0), key
    i = int(np.nanargmax(np.abs(ref.disturbance)))
    assert report.max_disturbance_k == int(series.k[i])
    assert report.max_disturbance_t_s == pytest.approx(float(series.t_s[i]))


@pytest.mark.parametrize("path", CAN_LOGS, ids=lambda p: p.name)
def test_can_logs_stream_exactly_and_agree_with_the_whole_log_path(path: Path):
    cfg = load_config()
    whole = _same_for_every_chunking(lambda c: st.CanLogSource(path, cfg, c), cfg, (1, 7, 64))
    _agrees_with_the_oracle(whole, cfg, rp.read_series(path, cfg))


def _gappy_log(n: int = 3000, seed: int = 3) -> StrokeLog:
    """A DEM-like stroke log with short gaps (bridged), long gaps (restarts) and missing air."""
    rng = np.random.default_rng(seed)
    k = np.arange(n, dtype=np.int64)
    air = 250.0 + 60.0 * np.sin(2 * np.pi * k / 300) + rng.normal(0, 3, n)
    torque = 0.45 * air + rng.normal(0, 1.5, n)
    valid = np.ones(n, dtype=bool)
    for start, length in ((100, 2), (400, 12), (401 + 600, 5), (1700, 1), (2100, 40)):
        valid[start : start + length] = False
    seg = np.where(valid, np.cumsum(valid & ~np.concatenate([[False], valid[:-1]])) - 1, -1)
    return StrokeLog(
        k=k,
        t_s=k * 0.02,
        segment=seg.astype(np.int64),
        valid=valid,
        rpm=np.full(n, 1500.0),
        air_mg=air,
        torque_nm=torque,
        cylinders=4,
        source_format="csv",
        extra={"channel": rng.normal(size=n)},
    )


def test_gaps_restart_the_observer_as_the_whole_log_path_does(tmp_path: Path):
    cfg = load_config()
    log = _gappy_log()
    whole = _same_for_every_chunking(
        lambda c: st.StrokeLogArraySource(log, c), cfg, (1, 5, 401, 1000)
    )
    assert whole[0].observer_restarts == 3  # the gaps of 12, 5 and 40 strokes
    _agrees_with_the_oracle(whole, cfg, rp.strokes_from_strokelog(log))
    # the same log as Parquet, read in batches
    path = tmp_path / "gappy.parquet"
    log.write_parquet(path)
    from_file = _same_for_every_chunking(lambda c: st.StrokeLogSource(path, c), cfg, (333,))
    for a, b in zip(from_file[1:], whole[1:], strict=True):
        assert np.array_equal(a, b, equal_nan=True)
    _agrees_with_the_oracle(from_file, cfg, rp.read_series(path, cfg))


@pytest.mark.parametrize("src", REAL, ids=lambda p: p.stem)
def test_real_me7_logs_stream_as_imported_and_replayed(src: Path):
    cfg = load_config(ME7)
    mapping = load_mapping("me7logger")
    whole = _same_for_every_chunking(
        lambda c: st.RecordingSource(src, mapping, None, c), cfg, (1000,)
    )
    log, _ = import_recording(src, mapping)
    _agrees_with_the_oracle(whole, cfg, rp.strokes_from_strokelog(log))
    assert whole[0].rpm_min == pytest.approx(float(np.nanmin(log.rpm[log.valid])))
    assert whole[0].rpm_max == pytest.approx(float(np.nanmax(log.rpm[log.valid])))


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_the_series_writer_writes_the_replay_series(tmp_path: Path, suffix: str):
    """Chunk by chunk, the columns of the in-memory replay (series_columns), the CSV as
    pandas writes one (every float at full precision, NaN empty)."""
    import pandas as pd

    cfg = load_config()
    path = DATA / "mvem_faults.csv"
    out = tmp_path / f"series{suffix}"
    st.replay_stream(path, cfg, chunk_strokes=100, series=out)
    ref = pd.DataFrame(rp.series_columns(rp.observe_log(cfg, rp.read_series(path, cfg))))
    got = pd.read_parquet(out) if suffix == ".parquet" else pd.read_csv(out)
    pd.testing.assert_frame_equal(got, ref, check_exact=True)
    if suffix == ".csv":
        written = tmp_path / "pandas.csv"
        ref.to_csv(written, index=False)
        assert out.read_text() == written.read_text()


def test_bad_logs_are_one_line_errors(tmp_path: Path):
    cfg = load_config()
    from ecu.errors import EcuDobError

    with pytest.raises(EcuDobError, match="does not exist"):
        st.replay_stream(tmp_path / "none.blf", cfg)
    with pytest.raises(ReplayError, match="does not exist"):
        list(st.CanLogSource(tmp_path / "none.blf", cfg).chunks())
    bad = tmp_path / "bad.asc"
    bad.write_text("date Mon Jan 1 00:00:00 2024\nbase hex timestamps absolute\n")
    with pytest.raises(ReplayError, match="holds no frames") as e:
        st.replay_stream(bad, cfg)
    assert "\n" not in str(e.value)
    # a 6-cylinder stroke log under a 4-cylinder nominal model
    log = _gappy_log(400)
    log.cylinders = 6
    p6 = tmp_path / "six.parquet"
    log.write_parquet(p6)
    from ecu.errors import ConfigError

    with pytest.raises(ConfigError, match=r"nominal\.cylinders = 6"):
        st.replay_stream(p6, cfg)


def test_a_can_log_without_engine_frames_is_refused(tmp_path: Path):
    import can

    cfg = load_config()
    path = tmp_path / "other.asc"
    with can.Logger(str(path)) as log:
        for i in range(20):
            log.on_message_received(
                can.Message(arbitration_id=0x7FF, data=b"\x00" * 8, timestamp=i)
            )
    with pytest.raises(ReplayError, match="no EngineTorque/EngineAir frames"):
        st.replay_stream(path, cfg)
