"""The pure control core: observer, feed-forward, actuator limits, the ignition path of the
torque split and the torque controller (the split's response to Fig. 2:
:mod:`ecu.control.split`).

Nothing here touches a clock, a bus or a file: the stroke index and the measured values
are passed in, the command is returned.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecu.control.controller import ControllerOutput, Mode, TorqueController
from ecu.control.feedforward import Feedforward
from ecu.control.limits import ActuatorLimits
from ecu.control.observer import DisturbanceObserver
from ecu.control.spark import IgnitionPath

if TYPE_CHECKING:
    from ecu.config import Config
    from ecu.control.native import NativeController


def stroke_controller(
    cfg: Config, *, observer_enabled: bool | None = None, spark_enabled: bool | None = None
) -> TorqueController | NativeController:
    """The controller for ``cfg`` (the ECU's, and ``hil simulate``'s):
    :class:`~ecu.control.native.NativeController` (the air path's stroke in C, the same
    floats) where it is built, else — no C compiler or Cython at build time,
    ``ECU_DOB_PURE=1``, the ignition path of the torque split — the
    :class:`TorqueController` it steps as (``observer_enabled``, ``spark_enabled``: as
    :meth:`TorqueController.from_config`)."""
    controller = TorqueController.from_config(
        cfg, observer_enabled=observer_enabled, spark_enabled=spark_enabled
    )
    if controller.spark is not None:
        return controller
    try:
        from ecu.control.native import NativeController
    except ImportError:  # not built here: Python
        return controller
    try:
        return NativeController(controller)
    except Exception:  # a controller it does not take (see NativeController): Python
        return controller


__all__ = [
    "ActuatorLimits",
    "ControllerOutput",
    "DisturbanceObserver",
    "Feedforward",
    "IgnitionPath",
    "Mode",
    "TorqueController",
    "stroke_controller",
]
