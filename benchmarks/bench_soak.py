"""Soak: the in-process bench in lockstep with random faults at 1 %, memory over length.

Each length runs in its own process (so its peak resident memory is its own); the figures
are the peak RSS, the strokes per second, and that every fault was counted and no command
left the actuator limits. ``ECU_DOB_SOAK_STROKES=10000,100000`` picks other lengths than
the default 10⁴, 10⁵, 10⁶ (the last takes several minutes).

    python benchmarks/bench_soak.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

FAULTS = [
    "drop:torque:0.01",
    "corrupt-crc:air:0.01",
    "duplicate:request:0.01",
    "delay=2:air:0.01",
    "skip-counter:torque:0.01",
]

_CHILD = """
import json, resource, sys, time
from hil.bench import run_in_process
from hil.config import load_config
from hil.faults import parse_fault
n = int(sys.argv[1])
faults = [parse_fault(t) for t in json.loads(sys.argv[2])]
t0 = time.perf_counter()
r = run_in_process(load_config(), n, faults=faults, seed=1, series=False).report
dt = time.perf_counter() - t0
print(json.dumps({
    "strokes": n, "seconds": dt, "strokes_per_s": n / dt,
    "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "injected": r.faults.injected, "detected": r.faults.detected,
    "commands_out_of_limits": r.commands_out_of_limits,
    "unhandled_exceptions": r.unhandled_exceptions, "final_mode": r.final_mode,
}))
"""


def run(lengths: list[int] | None = None) -> dict[str, float]:
    """Peak RSS and speed for each length; ratios of memory to the shortest run."""
    if lengths is None:
        env = os.environ.get("ECU_DOB_SOAK_STROKES", "10000,100000,1000000")
        lengths = [int(x) for x in env.split(",") if x]
    root = Path(__file__).resolve().parents[1]
    out: dict[str, float] = {}
    base = None
    for n in lengths:
        r = subprocess.run(
            [sys.executable, "-c", _CHILD, str(n), json.dumps(FAULTS)],
            capture_output=True, text=True, check=True, cwd=root,
        )  # fmt: skip
        res = json.loads(r.stdout.strip().splitlines()[-1])
        out[f"soak_{n}_peak_rss_mb"] = res["peak_rss_mb"]
        out[f"soak_{n}_strokes_per_s"] = res["strokes_per_s"]
        out[f"soak_{n}_faults_injected"] = float(sum(res["injected"].values()))
        out[f"soak_{n}_out_of_limits"] = float(res["commands_out_of_limits"])
        out[f"soak_{n}_exceptions"] = float(res["unhandled_exceptions"])
        base = base or res["peak_rss_mb"]
        out[f"soak_{n}_rss_over_shortest_ratio"] = res["peak_rss_mb"] / base
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:40s} {v:12.2f}")
