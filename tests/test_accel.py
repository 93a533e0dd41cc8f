"""The compiled hot path (``ecu.accel``, ``scripts/build_accel.py``) and its pure-Python
fallback compute the same, and a compiled module is loaded only while its source is the
one it was built from.

The rest of the suite runs with whatever ``make`` built (compiled where Cython and a C
compiler are there); the tests here run the fallback too, in child processes with
``ECU_DOB_PURE=1``: a bench run with faults compared value for value with the compiled
one, and the hot path's own unit tests.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from ecu import accel

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in (accel.PURE_ENV, accel.DIR_ENV)}
    env.update(extra)
    return env


_STATUS = (
    "import json, ecu.node.app, hil.bench, hil.config, ecu.accel as a; "
    "ecu.node.app.EcuApplication(hil.config.HilConfig()); "  # (imports the native core)
    "print(json.dumps([a.compiled(), a.stale()]))"
)


def _status(env: dict[str, str]) -> tuple[list[str], list[str]]:
    """(compiled, stale) modules of a fresh interpreter that imported the hot path."""
    out = subprocess.run(
        [sys.executable, "-c", _STATUS], env=env, capture_output=True, text=True, check=True,
        cwd=ROOT,
    ).stdout  # fmt: skip
    compiled, stale = json.loads(out)
    return compiled, stale


def test_build_is_current_where_it_can_be_built() -> None:
    """``make`` built every module, from the sources as they are — or its build said in
    its status why it could not (no Cython, no compiler, no Python headers), and everything
    runs as Python."""
    if os.environ.get(accel.PURE_ENV, "") not in ("", "0"):
        pytest.skip("the suite runs pure (ECU_DOB_PURE)")
    status = accel.build_status()
    if not status.get("ok"):
        pytest.skip(f"no compiled hot path here: {status.get('message', 'never built')}")
    compiled, stale = _status(_env())
    assert stale == [], f"sources changed since the build: {stale} (make test rebuilds them)"
    assert compiled == sorted(accel.COMPILED)


def test_pure_mode_imports_python(tmp_path: Path) -> None:
    compiled, stale = _status(_env(**{accel.PURE_ENV: "1"}))
    assert compiled == [] and stale == []


def test_a_changed_source_is_imported_as_python(tmp_path: Path) -> None:
    """A manifest whose hash is not the source's (as after an edit) loads that module as
    Python and the others compiled."""
    built = accel.build_dir()
    if not (built / accel.MANIFEST).is_file():
        pytest.skip("not built")
    copy = tmp_path / "accel"
    shutil.copytree(built, copy / built.name)
    manifest = json.loads((copy / built.name / accel.MANIFEST).read_text())
    manifest["sources"]["ecu.node.app"] = "0" * 64  # as if app.py had been edited
    (copy / built.name / accel.MANIFEST).write_text(json.dumps(manifest))
    compiled, stale = _status(_env(**{accel.DIR_ENV: str(copy)}))
    assert "ecu.node.app" not in compiled and stale == ["ecu.node.app"]
    assert "ecu.bus.codec" in compiled
    (copy / built.name / accel.MANIFEST).write_text("{not json")  # a broken build: all Python
    assert _status(_env(**{accel.DIR_ENV: str(copy)})) == ([], [])


_TIMING = {"strokes_per_s", "latency", "processes"}


def _bench(tmp: Path, env: dict[str, str]) -> dict[str, Any]:
    out = tmp / f"bench-{len(list(tmp.iterdir()))}.json"
    subprocess.run(
        [str(BIN / "hil"), "-q", "bench", "--strokes", "400",
         "--fault", "drop:torque@100+20", "--fault", "corrupt-crc:air@200+10",
         "--fault", "spoof:torque@300+30", "--json", str(out)],
        env=env, check=True, cwd=tmp, capture_output=True,
    )  # fmt: skip
    data: dict[str, Any] = json.loads(out.read_text())
    return {k: v for k, v in data.items() if k not in _TIMING}


def test_compiled_and_pure_bench_runs_are_the_same(tmp_path: Path) -> None:
    """Every figure of a bench run with faults (modes, detections, recovery, rms, worst
    steps, frame counts) is the same compiled and as Python; only the timings differ."""
    pure = _bench(tmp_path, _env(**{accel.PURE_ENV: "1"}))
    default = _bench(tmp_path, _env())
    assert pure == default
    assert pure["modes"]["OBSERVER_ACTIVE"] > 0


def test_hot_path_unit_tests_pass_as_python() -> None:
    """The hot path's own tests on the fallback (the suite runs them compiled)."""
    files = ["tests/test_hotpath.py", "tests/test_codec.py", "tests/test_supervision.py",
             "tests/test_controller.py", "tests/test_observer.py", "tests/test_realtime.py",
             "tests/test_fuzz.py", "tests/test_native.py"]  # fmt: skip
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *files],
        env=_env(**{accel.PURE_ENV: "1"}), cwd=ROOT, capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:]


def test_a_module_that_does_not_load_is_imported_as_python(tmp_path: Path) -> None:
    """A current build whose binary does not load (here not an ELF file at all; a build for
    another C library fails the same way) costs speed, not the command: that module is
    imported from its source. (A binary cut short can crash ``dlopen`` with SIGBUS, which
    nothing catches: ``scripts/build_accel.py`` moves every file into place atomically.)"""
    built = accel.build_dir()
    if not (built / accel.MANIFEST).is_file():
        pytest.skip("not built")
    copy = tmp_path / "accel"
    shutil.copytree(built, copy / built.name)
    so = accel.extension_path(copy / built.name, "ecu.node.latency")
    so.write_bytes(b"not a shared object\n" * 64)
    code = (
        "import json, ecu.accel as a, ecu.node.latency as m, hil.bench; "
        "h = m.LatencyHistogram(); h.add(1500); "
        "print(json.dumps([a.compiled(), sorted(a.failed()), h.count, m.__file__]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=_env(**{accel.DIR_ENV: str(copy)}),
        capture_output=True, text=True, check=True, cwd=ROOT,
    ).stdout  # fmt: skip
    compiled, failed, count, file = json.loads(out)
    assert failed == ["ecu.node.latency"] and "ecu.node.latency" not in compiled
    assert "ecu.node.app" in compiled and count == 1 and file.endswith("latency.py")
