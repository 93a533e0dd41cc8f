"""Run every command's JSON figures into a directory, or compare two such directories.

A refactoring must leave every figure the commands report unchanged. ``capture`` runs a
fixed set of commands (simulate, bench in process with faults and with spark, replay of
both golden logs and of a real ME7 log, import, identify, tune-q, analyze, fleet) and keeps
their JSON; ``compare`` walks two captures key by key, timing keys aside, and prints every
difference (exit 1 if there is one).

Examples
--------
::

    python scripts/compare_figures.py capture out/figures-before
    # ... change the code ...
    python scripts/compare_figures.py capture out/figures-after
    python scripts/compare_figures.py compare out/figures-before out/figures-after
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
ME7 = "configs/me7-audi-2.7t.toml"
DRIVE = "tests/data/real/log_typical_20180429_140259.csv"

# (name, argv); "{out}" is the capture directory. Order matters where one uses another's file.
COMMANDS: list[tuple[str, list[str]]] = [
    ("simulate", ["hil", "simulate", "--strokes", "1200", "--json", "{out}/simulate.json"]),
    (
        "simulate-gearshift",
        [
            "hil",
            "simulate",
            "--strokes",
            "1200",
            "--set",
            "scenario.kind=gearshift",
            "--json",
            "{out}/simulate-gearshift.json",
        ],
    ),
    (
        "bench",
        [
            "hil",
            "bench",
            "--strokes",
            "1200",
            "--json",
            "{out}/bench.json",
            "--log",
            "{out}/dem.blf",
        ],
    ),
    (
        "bench-faults",
        [
            "hil",
            "bench",
            "--strokes",
            "1200",
            "--fault",
            "drop:torque@400+20",
            "--fault",
            "corrupt-crc:air@600+20",
            "--fault",
            "duplicate:torque:0.01",
            "--seed",
            "3",
            "--json",
            "{out}/bench-faults.json",
        ],
    ),
    (
        "bench-spark",
        [
            "hil",
            "bench",
            "--strokes",
            "1200",
            "--set",
            "spark.enabled=true",
            "--json",
            "{out}/bench-spark.json",
        ],
    ),
    (
        "replay-gearshift",
        ["hil", "replay", "tests/data/mvem_gearshift.blf", "--json", "{out}/replay-gearshift.json"],
    ),
    (
        "replay-faults",
        ["hil", "replay", "tests/data/mvem_faults.csv", "--json", "{out}/replay-faults.json"],
    ),
    (
        "import-drive",
        [
            "hil",
            "import",
            DRIVE,
            "--out",
            "{out}/drive.parquet",
            "--json",
            "{out}/import-drive.json",
        ],
    ),
    (
        "replay-drive",
        [
            "hil",
            "replay",
            "{out}/drive.parquet",
            "--config",
            ME7,
            "--intervention",
            "mibas_w",
            "--intervention-scale",
            "6",
            "--json",
            "{out}/replay-drive.json",
        ],
    ),
    (
        "import-dem",
        [
            "hil",
            "import",
            "{out}/dem.blf",
            "--out",
            "{out}/dem.parquet",
            "--mapping",
            "ecu-dob",
            "--json",
            "{out}/import-dem.json",
        ],
    ),
    (
        "identify",
        [
            "ecu",
            "identify",
            "{out}/dem.parquet",
            "--json",
            "{out}/identify.json",
            "--toml",
            "{out}/id.toml",
        ],
    ),
    (
        "tune-q",
        [
            "ecu",
            "tune-q",
            "--config",
            "{out}/id.toml",
            "--set",
            "tune.spread.eta=0.06",
            "--json",
            "{out}/tune-q.json",
            "--toml",
            "{out}/cal.toml",
        ],
    ),
    ("analyze", ["ecu", "analyze", "--json", "{out}/analyze.json"]),
    (
        "fleet",
        [
            "hil",
            "fleet",
            "tests/data/",
            "--config",
            ME7,
            "--workers",
            "0",
            "--out",
            "{out}/fleet.parquet",
            "--json",
            "{out}/fleet.json",
        ],
    ),
]

# Keys whose values are measurements of the machine, not of the engine or the controller.
TIMING = {
    "duration_s",
    "wall_s",
    "latency",
    "max_us",
    "p50_us",
    "p99_us",
    "logs_per_s",
    "strokes_per_s",
    "deadline_misses",
    "late",
    "late_commands",
    "receive_buffer_bytes",
    "workers",
    "scheduler",
    "file",
    "source",
    "processes",
}


def _timing(key: str) -> bool:
    return key in TIMING


def capture(out: Path, bin_dir: Path) -> int:
    """Run :data:`COMMANDS` with the executables of ``bin_dir``; keep their JSON in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    failed = 0
    for name, argv in COMMANDS:
        cmd = [str(bin_dir / argv[0])] + [a.replace("{out}", str(out)) for a in argv[1:]]
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=os.environ)
        (out / f"{name}.log").write_text(done.stdout + done.stderr)
        print(f"{name}: exit {done.returncode}", flush=True)
        failed += done.returncode not in (0, 1)
    return 1 if failed else 0


def _walk(a: Any, b: Any, where: str, diffs: list[str], rtol: float) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if _timing(str(k)):
                continue
            if k not in a or k not in b:
                diffs.append(f"{where}.{k}: only in {'after' if k not in a else 'before'}")
                continue
            _walk(a[k], b[k], f"{where}.{k}", diffs, rtol)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            diffs.append(f"{where}: length {len(a)} → {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _walk(x, y, f"{where}[{i}]", diffs, rtol)
    elif isinstance(a, float) and isinstance(b, float | int) and not isinstance(b, bool):
        if not (math.isclose(a, b, rel_tol=rtol, abs_tol=1e-12) or (a != a and b != b)):
            diffs.append(f"{where}: {a!r} → {b!r}")
    elif a != b:
        diffs.append(f"{where}: {a!r} → {b!r}")


def compare(before: Path, after: Path, rtol: float) -> int:
    """Print every figure that differs between two captures; 0 if none."""
    diffs: list[str] = []
    names = sorted(p.name for p in before.glob("*.json"))
    for name in names:
        if not (after / name).exists():
            diffs.append(f"{name}: missing after")
            continue
        a = json.loads((before / name).read_text())
        b = json.loads((after / name).read_text())
        _walk(a, b, name, diffs, rtol)
    compared = sum(1 for n in names if (after / n).exists())
    for d in diffs:
        print(d)
    print(
        f"{compared} JSON files compared key by key (timing keys aside): {len(diffs)} differences"
    )
    return 1 if diffs else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("capture")
    c.add_argument("out", type=Path)
    c.add_argument("--bin", type=Path, default=Path(sys.executable).parent)
    k = sub.add_parser("compare")
    k.add_argument("before", type=Path)
    k.add_argument("after", type=Path)
    k.add_argument("--rtol", type=float, default=0.0)
    a = p.parse_args()
    if a.what == "capture":
        if a.out.exists():
            shutil.rmtree(a.out)
        return capture(a.out.resolve(), a.bin)
    return compare(a.before, a.after, a.rtol)


if __name__ == "__main__":
    sys.exit(main())
