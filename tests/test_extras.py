"""The core install runs the ECU and the bench; each optional feature names its extra.

Each case runs a command in a fresh interpreter in which the optional libraries are made
unimportable (``sys.modules[name] = None``), as on a machine with only the core install.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
OPTIONAL = (
    "asammdf",
    "pandas",
    "pyarrow",
    "dask",
    "distributed",
    "matplotlib",
    "rich",
    "cryptography",
)

_RUN = """
import sys
for name in {blocked!r}:
    sys.modules[name] = None
from {cli}.cli import main
sys.exit(main({argv!r}))
"""


def _run(
    cli: str, argv: list[str], blocked: tuple[str, ...], cwd: Path
) -> subprocess.CompletedProcess[str]:
    code = _RUN.format(blocked=blocked, cli=cli, argv=argv)
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def test_core_install_runs_simulate_bench_and_a_replay(tmp_path: Path) -> None:
    for cli, argv in [
        ("hil", ["simulate", "--strokes", "300", "--json", "sim.json"]),
        ("hil", ["bench", "--strokes", "300", "--json", "bench.json"]),
        ("hil", ["replay", str(DATA / "mvem_faults.csv"), "--json", "replay.json"]),
        ("ecu", ["analyze", "--json", "analyze.json"]),
    ]:
        done = _run(cli, argv, OPTIONAL, tmp_path)
        assert done.returncode == 0, (argv, done.stderr[-2000:])
    for name in ("sim.json", "bench.json", "replay.json", "analyze.json"):
        assert (tmp_path / name).stat().st_size > 100


@pytest.mark.parametrize(
    ("blocked", "extra", "cli", "argv"),
    [
        (("matplotlib",), "plots", "hil", ["simulate", "--strokes", "300", "--plot", "sim.png"]),
        (
            ("pyarrow", "pandas"),
            "tables",
            "hil",
            [
                "import",
                str(DATA / "real" / "log_typical_20180429_140259.csv"),
                "--out",
                "d.parquet",
            ],
        ),
        (("dask", "distributed"), "fleet", "hil", ["fleet", str(DATA), "--out", "f.parquet"]),
        (("rich",), "tui", "hil", ["monitor", "--log", str(DATA / "mvem_faults.csv")]),
        (
            ("cryptography",),
            "secoc",
            "hil",
            [
                "bench",
                "--fd",
                "--strokes",
                "300",
                "--set",
                "bus.secoc.enabled=true",
                "--set",
                "bus.secoc.keys=keys.toml",
            ],
        ),
    ],
)
def test_a_missing_extra_is_one_line_naming_it(
    tmp_path: Path, blocked: tuple[str, ...], extra: str, cli: str, argv: list[str]
) -> None:
    keys = tmp_path / "keys.toml"  # the SecOC key file (0600), for the secoc case
    keys.write_text('key = "000102030405060708090a0b0c0d0e0f"\n')
    keys.chmod(0o600)
    done = _run(cli, argv, blocked, tmp_path)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr[-2000:]
    assert f"'{extra}' extra" in lines[0] and f"ecu-dob[{extra}]" in lines[0]
    assert not [p for p in tmp_path.iterdir() if p.suffix in (".png", ".parquet", ".json")]


def test_the_extras_named_are_the_package_extras() -> None:
    import tomllib

    from ecu.extras import EXTRAS

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    assert set(EXTRAS) == set(extras) - {"all", "dev"}
    assert extras["all"] == [f"ecu-dob[{','.join(EXTRAS)}]"]
