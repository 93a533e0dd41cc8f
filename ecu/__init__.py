"""ecu-dob: stroke-synchronous engine torque control by a discrete-event disturbance observer.

The public face of the ECU side: the control core, its configuration, the model and the
three studies (analysis, identification, the Q design). Each name is loaded on first use
(:mod:`ecu.lazy`).

Examples
--------
>>> from ecu import TorqueController, load_config
>>> controller = TorqueController.from_config(load_config())
>>> controller.reset(100.0)  # steady at 100 N·m
>>> out = controller.step(0, 100.0, 100.0)  # stroke 0: measured, requested (N·m)
>>> round(out.air_command, 1) == round(controller.nominal.steady_state_air(100.0), 1)
True
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecu.lazy import lazy_exports

if TYPE_CHECKING:
    from ecu.analysis.study import analyze
    from ecu.bus.codec import FrameCodec
    from ecu.config import PAPER_PRESET, Config, load_config
    from ecu.control import (
        ActuatorLimits,
        ControllerOutput,
        DisturbanceObserver,
        Feedforward,
        Mode,
        TorqueController,
    )
    from ecu.errors import ConfigError, EcuDobError
    from ecu.identification import IdentificationReport, IdentifyOptions, identify, read_stroke_log
    from ecu.lti import LinearFilter, TransferFunction
    from ecu.model import DemParameters
    from ecu.node import EcuApplication
    from ecu.tuning import TuneReport, UncertaintyBox, tune

_WHERE = {
    "analyze": "ecu.analysis.study",
    "FrameCodec": "ecu.bus.codec",
    "PAPER_PRESET": "ecu.config",
    "Config": "ecu.config",
    "load_config": "ecu.config",
    "ActuatorLimits": "ecu.control",
    "ControllerOutput": "ecu.control",
    "DisturbanceObserver": "ecu.control",
    "Feedforward": "ecu.control",
    "Mode": "ecu.control",
    "TorqueController": "ecu.control",
    "ConfigError": "ecu.errors",
    "EcuDobError": "ecu.errors",
    "IdentificationReport": "ecu.identification",
    "IdentifyOptions": "ecu.identification",
    "identify": "ecu.identification",
    "read_stroke_log": "ecu.identification",
    "LinearFilter": "ecu.lti",
    "TransferFunction": "ecu.lti",
    "DemParameters": "ecu.model",
    "EcuApplication": "ecu.node",
    "TuneReport": "ecu.tuning",
    "UncertaintyBox": "ecu.tuning",
    "tune": "ecu.tuning",
}

__all__ = [
    "PAPER_PRESET",
    "ActuatorLimits",
    "Config",
    "ConfigError",
    "ControllerOutput",
    "DemParameters",
    "DisturbanceObserver",
    "EcuApplication",
    "EcuDobError",
    "Feedforward",
    "FrameCodec",
    "IdentificationReport",
    "IdentifyOptions",
    "LinearFilter",
    "Mode",
    "TorqueController",
    "TransferFunction",
    "TuneReport",
    "UncertaintyBox",
    "analyze",
    "identify",
    "load_config",
    "read_stroke_log",
    "tune",
]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
