"""``hil bench``: plant, TCU and ECU on one bus.

On python-can's ``virtual`` interface the three run in this process, stepped in a fixed
order (deterministic, lockstep or paced in real time: :mod:`hil.bench.inprocess`). On any
other interface (SocketCAN ``vcan0``, a real CAN adapter) they run as three processes —
``hil plant``, ``hil tcu`` and ``ecu run`` — and the bench gathers their reports
(:mod:`hil.bench.processes`). Both make the same report (:mod:`hil.bench.report`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ecu.node.bus import IN_PROCESS, resolve_bus
from hil.bench.figures import FaultBook, Tracking
from hil.bench.inprocess import InProcessBench, run_in_process
from hil.bench.processes import run_processes
from hil.bench.report import (
    LOG_EPOCH_S,
    BenchError,
    BenchReport,
    BenchRun,
    FaultSummary,
    check_bench_config,
    detected,
)
from hil.config import HilConfig
from hil.faults import FaultSpec

__all__ = [
    "LOG_EPOCH_S",
    "BenchError",
    "BenchReport",
    "BenchRun",
    "FaultBook",
    "FaultSummary",
    "InProcessBench",
    "Tracking",
    "check_bench_config",
    "detected",
    "run_bench",
    "run_in_process",
    "run_processes",
    "runs_in_process",
]


def run_bench(
    cfg: HilConfig,
    strokes: int,
    log: str | Path | None = None,
    *,
    faults: Sequence[FaultSpec] = (),
    seed: int = 0,
    **in_process: Any,
) -> BenchRun:
    """``hil bench``: in this process on ``virtual`` (or this package's in-process
    interface, :mod:`ecu.node.localbus`), else as three processes.

    ``in_process``: the hooks of :func:`run_in_process` (``on_stroke``, ``on_phase``,
    ``listener``), used when the bench runs in this process (:func:`runs_in_process`).

    The bus is resolved first (:func:`ecu.node.bus.resolve_bus`): python-can's own
    configuration counts when the configuration names no bus, and the node processes are
    given the bus that was resolved.

    Examples
    --------
    Plant, TCU and ECU on python-can's ``virtual`` bus, the same 400 strokes as
    ``simulate(cfg, 400)``: the CAN rounding moves the torque by a few mN·m.

    >>> from hil.bench import run_bench
    >>> from hil.config import load_config
    >>> run = run_bench(load_config(overrides=["bus.interface=virtual"]), 400)
    >>> r = run.report
    >>> r.final_mode, r.deadline_misses, round(r.rms_error, 2), round(r.simulate_rms_error, 2)
    ('OBSERVER_ACTIVE', 0, 5.45, 5.45)
    >>> r.frames_sent["ThrottleAirCommand"], round(r.max_deviation_from_simulate, 3)
    (400, 0.006)
    """
    kwargs, _ = resolve_bus(cfg)
    if kwargs["interface"] in IN_PROCESS:
        run = run_in_process(cfg, strokes, log, faults=faults, seed=seed, **in_process)
    else:
        bus = cfg.bus.model_copy(
            update={"interface": kwargs["interface"], "channel": kwargs["channel"]}
        )
        cfg = cfg.model_copy(update={"bus": bus})
        run = run_processes(cfg, strokes, log, faults=faults, seed=seed)
    run.fault_windows = [(f.text, f.start, f.end) for f in faults if f.rate is None]
    return run


def runs_in_process(cfg: HilConfig) -> bool:
    """``hil bench`` runs the three nodes in this process (the bus resolves to ``virtual``)."""
    return bool(resolve_bus(cfg)[0]["interface"] in IN_PROCESS)
