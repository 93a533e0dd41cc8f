"""The recording formats' optional library: an MDF file (a time-based recording or a bus log)
without asammdf installed is one line naming the ``mdf`` extra (``ecu.extras.require``),
from the reader and from ``hil import`` (exit 2, nothing written), not an ImportError."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from ecu.bus.codec import DEFAULT_DBC_PATH
from ecu.extras import MissingExtraError
from hil.cli import main as hil_main
from hil.recording import ChannelSpec, detect_format, read_can, read_mdf
from tests.test_recording import write_mf4

NEEDS_MDF = r"reading MDF (files|bus logs) needs the 'mdf' extra: pip install 'ecu-dob\[mdf\]'"


@pytest.fixture
def mf4(tmp_path: Path) -> Path:
    pytest.importorskip("asammdf")
    return write_mf4(tmp_path / "r.mf4")  # written while asammdf is there


def test_an_mdf_file_without_asammdf_names_the_extra(mf4, monkeypatch):
    monkeypatch.setitem(sys.modules, "asammdf", None)  # import asammdf → ImportError
    with pytest.raises(MissingExtraError, match=NEEDS_MDF):
        detect_format(mf4)
    with pytest.raises(MissingExtraError, match=NEEDS_MDF):
        read_mdf(mf4, ChannelSpec(("EngSpeed",)))
    with pytest.raises(MissingExtraError, match=NEEDS_MDF):  # a bus log, read by python-can
        read_can(mf4, DEFAULT_DBC_PATH, ChannelSpec(("EngineAir.rpm",)))


def test_hil_import_of_an_mdf_file_without_asammdf_is_one_line(mf4, tmp_path, monkeypatch, capfd):
    tree = tmp_path / "m.toml"
    tree.write_text(
        '[speed]\nsource = "EngSpeed"\n[air]\nsource = "MAF"\nunit = "kg/h"\n'
        '[torque]\nsource = "IndTorque"\n'
    )
    out = tmp_path / "o.parquet"
    monkeypatch.setitem(sys.modules, "asammdf", None)
    capfd.readouterr()
    assert hil_main(["import", str(mf4), "--mapping", str(tree), "--out", str(out)]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "'mdf' extra" in err[0] and "Traceback" not in err[0]
    assert not out.exists()
