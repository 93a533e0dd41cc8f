"""Hardware-in-the-loop world around the ECU: plants, nodes, scenarios, bench, replay, fleet.

The public face of the world side: its configuration and the five jobs — simulate, bench,
import, replay, fleet. Each name is loaded on first use (:mod:`ecu.lazy`).

Examples
--------
>>> from hil import load_config, simulate
>>> result = simulate(load_config(), 300)
>>> result.report.strokes
300
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecu.lazy import lazy_exports

if TYPE_CHECKING:
    from hil.bench import BenchReport, run_bench
    from hil.config import HilConfig, load_config
    from hil.fleet import FleetSettings, run_fleet
    from hil.recording import import_recording, import_to_parquet, load_mapping
    from hil.replay import ReplayReport, observe_log, read_log, read_series
    from hil.simulation import SimulationReport, SimulationResult, simulate

_WHERE = {
    "BenchReport": "hil.bench",
    "run_bench": "hil.bench",
    "HilConfig": "hil.config",
    "load_config": "hil.config",
    "FleetSettings": "hil.fleet",
    "run_fleet": "hil.fleet",
    "import_recording": "hil.recording",
    "import_to_parquet": "hil.recording",
    "load_mapping": "hil.recording",
    "ReplayReport": "hil.replay",
    "observe_log": "hil.replay",
    "read_log": "hil.replay",
    "read_series": "hil.replay",
    "SimulationReport": "hil.simulation",
    "SimulationResult": "hil.simulation",
    "simulate": "hil.simulation",
}

__all__ = [
    "BenchReport",
    "FleetSettings",
    "HilConfig",
    "ReplayReport",
    "SimulationReport",
    "SimulationResult",
    "import_recording",
    "import_to_parquet",
    "load_config",
    "load_mapping",
    "observe_log",
    "read_log",
    "read_series",
    "run_bench",
    "run_fleet",
    "simulate",
]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
