"""Write the synthetic engine logs in tests/data (deterministic: seeded plants).

    .venv/bin/python scripts/make_test_logs.py

All logs are SYNTHETIC: recorded from this project's plant models on python-can's virtual
bus, not from an engine. See tests/data/README.md.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import can

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EngineAir, EngineTorque
from ecu.io import write_with
from ecu.model import stroke_period_s
from hil.bench import LOG_EPOCH_S, run_bench
from hil.config import load_config
from hil.plants.base import FIRING_ORDER
from hil.plants.mvem import MvemPlant, load_parameters, throttle_step_experiment

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


def throttle_step_log(path: Path, strokes: int = 800, step_at: int = 300) -> None:
    """The paper's Fig. 9 experiment on the nonlinear plant, as the plant's frames."""
    plant = MvemPlant(load_parameters(None, load={"dyno": {"rpm": 1500.0}}))
    res = throttle_step_experiment(
        plant, angle_from_deg=5.0, angle_to_deg=7.5, step_at=step_at, strokes=strokes
    )
    codec = FrameCodec()
    period = stroke_period_s(1500.0)

    def write(tmp: Path) -> None:
        with can.Logger(str(tmp)) as log:
            for k in range(strokes):
                t = LOG_EPOCH_S + k * period
                cylinder = FIRING_ORDER[k % len(FIRING_ORDER)]
                for frame in (
                    EngineTorque(k, float(res.torque_nm[k]), cylinder),
                    EngineAir(k, float(res.throttle_air_mg[k]), float(res.rpm[k])),
                ):
                    msg = codec.pack(frame)
                    msg.timestamp = t
                    log.on_message_received(msg)

    write_unless_same(path, write)


def write_unless_same(path: Path, write: Callable[[Path], None]) -> None:
    """Write ``path``, but keep the old file when only the ASC ``date`` header (the wall
    clock at writing) would change: a rerun leaves the tracked logs untouched."""
    with tempfile.TemporaryDirectory() as tmpdir:
        fresh = Path(tmpdir) / path.name
        write(fresh)
        if path.is_file() and _body(path) == _body(fresh):
            return
        write_with(path, lambda tmp: shutil.copyfile(fresh, tmp))


def _body(path: Path) -> list[str]:
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    return [ln for ln in lines if not ln.startswith("date ")]


def main() -> int:
    mvem = ["plant.kind=mvem"]
    jobs = [
        (
            "mvem_gearshift.blf",
            [*mvem, "scenario.kind=gearshift", "scenario.start_stroke=220"],
            600,
        ),
        (
            "dem_nominal_sine.log",
            [
                "plant.K=0.5",
                "plant.eta=0.4",
                "scenario.kind=sine",
                "scenario.amplitude=5",
                "scenario.torque=150",
            ],
            400,
        ),
        (
            "mvem_faults.csv",
            [
                *mvem,
                "scenario.kind=sine",
                "scenario.amplitude=10",
                "faults.torque_corrupt=[[150,154]]",
                "faults.air_drop=[[250,253]]",
            ],
            400,
        ),
    ]
    for name, overrides, strokes in jobs:
        run_bench(load_config(overrides=overrides), strokes, log=DATA / name)
        print(f"wrote {DATA / name}")
    throttle_step_log(DATA / "mvem_throttle_step.asc")
    print(f"wrote {DATA / 'mvem_throttle_step.asc'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
