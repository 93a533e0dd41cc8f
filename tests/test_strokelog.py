"""``ecu.strokelog``: one stroke-log format and one dataclass from ``hil import`` to ``ecu
identify`` (the whole-log reader and the identification's batch reader give the same log),
and pyarrow / pandas (the ``tables`` extra) missing is one line naming the extra."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from ecu.cli import main as ecu_main
from ecu.extras import MissingExtraError
from ecu.identification import IdentifyOptions, identify, read_stroke_log
from ecu.strokelog import StrokeLog, read_strokelog
from hil.recording import import_to_parquet, load_mapping

DATA = Path(__file__).parent / "data"
NEEDS_TABLES = r"needs the 'tables' extra: pip install 'ecu-dob\[tables\]'"


@pytest.fixture(scope="module")
def gearshift(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("strokelog") / "gearshift.parquet"
    import_to_parquet(DATA / "mvem_gearshift.blf", load_mapping("ecu-dob"), out)
    return out


def test_both_readers_give_the_one_stroke_log(gearshift):
    whole = read_strokelog(gearshift)
    fit = read_stroke_log(gearshift, batch_strokes=100)
    assert type(whole) is type(fit) is StrokeLog
    assert len(whole) == len(fit) == 598 and whole.name == fit.name == gearshift.name
    for name in ("k", "t_s", "segment", "valid", "rpm", "air_mg", "torque_nm"):
        a, b = getattr(whole, name), getattr(fit, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), name
    assert fit.torque_resolution > 0 and whole.torque_resolution == 0  # ours: the DBC's step
    opts = IdentifyOptions(bootstrap=0, delays=(1, 2), max_nfev=30)
    assert identify([whole], options=opts).d == identify([fit], options=opts).d


def test_a_log_without_an_index_counts_its_strokes_and_round_trips(tmp_path):
    valid = np.array([True, True, False, True])
    log = StrokeLog(
        segment=np.array([0, 0, -1, 1]),
        valid=valid,
        rpm=np.full(4, 1500.0),
        air_mg=np.array([300.0, 310.0, np.nan, 305.0]),
        torque_nm=np.array([120.0, 124.0, np.nan, 122.0]),
        cylinders=6,
        t_s=np.arange(4) * 0.02,
        gear=np.array([2.0, 2.0, np.nan, 3.0]),
        extra={"lambda": np.array([1.0, 0.99, np.nan, 1.01])},
    )
    assert log.k.tolist() == [0, 1, 2, 3] and len(log) == 4
    assert log.strokes_invalid == 1 and log.segments == 2
    log.write_parquet(tmp_path / "l.parquet")
    back = read_strokelog(tmp_path / "l.parquet")
    assert list(back.columns()) == ["k", "t_s", "segment", "valid", "rpm", "air_mg",
                                    "torque_nm", "gear", "lambda"]  # fmt: skip
    for name, col in log.columns().items():
        assert np.array_equal(back.columns()[name], col, equal_nan=col.dtype.kind == "f"), name
    assert back.cylinders == 6 and back.gear is not None and back.extra.keys() == {"lambda"}


def test_without_pyarrow_a_stroke_log_names_the_tables_extra(gearshift, tmp_path, monkeypatch):
    log = StrokeLog.from_arrays(np.full(10, 300.0), np.full(10, 120.0))
    for name in ("pyarrow", "pyarrow.parquet"):
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(MissingExtraError, match=r"a stroke log \(Parquet\) " + NEEDS_TABLES):
        log.write_parquet(tmp_path / "x.parquet")
    assert list(tmp_path.iterdir()) == []  # nothing half-written
    with pytest.raises(MissingExtraError, match=NEEDS_TABLES):
        read_strokelog(gearshift)


def test_without_pandas_a_dataframe_names_the_tables_extra(monkeypatch):
    log = StrokeLog.from_arrays(np.full(10, 300.0), np.full(10, 120.0))
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(MissingExtraError, match=r"a stroke log as a DataFrame " + NEEDS_TABLES):
        log.to_dataframe()


def test_ecu_identify_without_pyarrow_is_one_line(gearshift, tmp_path, monkeypatch, capfd):
    for name in ("pyarrow", "pyarrow.parquet"):
        monkeypatch.setitem(sys.modules, name, None)
    capfd.readouterr()
    out = tmp_path / "id.json"
    assert ecu_main(["identify", str(gearshift), "--json", str(out)]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'tables' extra" in err[0], err
    assert not out.exists()
