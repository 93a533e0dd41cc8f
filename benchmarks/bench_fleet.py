"""Fleet scaling: logs and strokes per second for 1 and 2 workers (and serially) on this
machine, the parallel efficiency, and the time of a 10⁶-plant robust-design sweep.

The fleet is 12 synthetic CAN logs of 20 000 strokes (.blf, as ``hil bench --log`` writes
them) and the two real ME7 logs; each run's time is from the first task to the last row.
The LocalCluster's start is reported on its own, and its workers import the replay's
modules before the clock starts (as they would have after their first log). The sweep
runs in this process (numpy's BLAS may use every core here) and on LocalClusters of 1 and
2 workers (one BLAS thread each, Dask's default). On a shared machine the figures move
with its load: compare the ones of one run.

``split_*``: one stroke log of 10⁶ strokes (a gap of 20 strokes every 2 000, so that the
observer restarts there) replayed as one task and, with ``split_strokes = 250 000``, as
ranges on a LocalCluster of 2 workers (the table's row is the same: asserted).
``python benchmarks/bench_fleet.py --split`` runs that part alone.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

LOGS = 12
STROKES = 20_000


def _fleet(tmp: Path) -> list[str]:
    import bench_stream

    first = tmp / "log00.blf"
    bench_stream.make_log(first, STROKES)
    for i in range(1, LOGS):
        shutil.copy(first, tmp / f"log{i:02d}.blf")
    for src in sorted((ROOT / "tests" / "data" / "real").glob("*.csv")):
        shutil.copy(src, tmp / src.name)
    return [str(tmp)]


def _warm() -> None:
    """On a worker: the imports of a replay."""
    import scipy.signal  # noqa: F401

    import ecu.bus.codec  # noqa: F401
    import hil.fleet.task
    import hil.stream  # noqa: F401


def run() -> dict[str, float]:
    from hil.fleet import expand_logs, load_settings, run_fleet
    from hil.fleet.engine import _gather, local_cluster

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        refs = expand_logs(_fleet(Path(d)))
        settings = load_settings([str(ROOT / "configs" / "me7-audi-2.7t.toml")])
        serial = run_fleet(refs, settings, workers=0)
        strokes = sum(r.strokes or 0 for r in serial.rows)
        out["serial_logs_per_s"] = len(refs) / serial.wall_s
        out["serial_strokes_per_s"] = strokes / serial.wall_s
        for n in (1, 2):
            t0 = time.perf_counter()
            with local_cluster(n) as client:
                out[f"cluster_start_{n}_workers_s"] = time.perf_counter() - t0
                client.run(_warm)
                t0 = time.perf_counter()
                rows = _gather(client, refs, settings, lambda row: None)
                wall = time.perf_counter() - t0
            assert all(r.ok for r in rows)
            out[f"workers_{n}_logs_per_s"] = len(refs) / wall
            out[f"workers_{n}_strokes_per_s"] = strokes / wall
        out["efficiency_2_workers"] = out["workers_2_strokes_per_s"] / (
            2 * out["workers_1_strokes_per_s"]
        )
    from ecu.analysis.sampling import sample_study
    from ecu.config import load_config

    cfg = load_config()
    for workers in (0, 1, 2):
        t0 = time.perf_counter()
        rep = sample_study(cfg, 1_000_000, seed=0, chunk_size=50_000, workers=workers)
        out[f"sweep_1e6_plants_{workers}_workers_s"] = time.perf_counter() - t0
    out["sweep_1e6_failure_fraction"] = rep.failure_fraction
    return out


def _big_strokelog(path: Path, n: int = 1_000_000) -> None:
    import numpy as np

    from ecu.segments import segments_of
    from ecu.strokelog import StrokeLog

    rng = np.random.default_rng(3)
    k = np.arange(n)
    air = 300.0 + 50.0 * np.sin(2 * np.pi * k / 500) + rng.normal(0, 2, n)
    torque = 0.45 * air + rng.normal(0, 1, n)
    valid = (k % 2000) >= 20
    StrokeLog(
        k=k,
        t_s=k * 0.02,
        segment=segments_of(valid),
        valid=valid,
        rpm=np.full(n, 1500.0),
        air_mg=np.where(valid, air, np.nan),
        torque_nm=np.where(valid, torque, np.nan),
        cylinders=4,
        source_format="can",
    ).write_parquet(path)


def run_split() -> dict[str, float]:
    """A large stroke log as one task and as range tasks on 2 workers."""
    from hil.fleet import expand_logs, load_settings, run_fleet
    from hil.fleet.engine import _gather, local_cluster

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "big.parquet"
        _big_strokelog(path)
        refs = expand_logs([str(path)])
        whole = load_settings([])
        split = load_settings([], split_strokes=250_000)
        serial = run_fleet(refs, whole, workers=0)
        out["split_serial_one_task_s"] = serial.wall_s
        with local_cluster(2) as client:
            client.run(_warm)
            rows = {}
            for name, settings in (("one_task", whole), ("ranges", split)):
                t0 = time.perf_counter()
                rows[name] = _gather(client, refs, settings, lambda row: None)
                out[f"split_2_workers_{name}_s"] = time.perf_counter() - t0
        a, b = (rows[k][0].to_json() for k in ("one_task", "ranges"))
        a.pop("wall_s")
        b.pop("wall_s")
        assert a == b, "the split row differs"
        out["split_strokes_per_s_ranges"] = 1_000_000 / out["split_2_workers_ranges_s"]
        out["split_speedup"] = out["split_2_workers_one_task_s"] / out["split_2_workers_ranges_s"]
    return out


if __name__ == "__main__":
    for k, v in (run_split() if sys.argv[1:] == ["--split"] else {**run(), **run_split()}).items():
        print(f"{k:40s} {v:14.4f}")
