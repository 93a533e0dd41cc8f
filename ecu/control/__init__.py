"""The pure control core: observer, feed-forward, actuator limits, the ignition path of the
torque split and the torque controller (the split's response to Fig. 2:
:mod:`ecu.control.split`).

Nothing here touches a clock, a bus or a file: the stroke index and the measured values
are passed in, the command is returned.
"""

from __future__ import annotations

from ecu.control.controller import ControllerOutput, Mode, TorqueController
from ecu.control.feedforward import Feedforward
from ecu.control.limits import ActuatorLimits
from ecu.control.observer import DisturbanceObserver
from ecu.control.spark import IgnitionPath

__all__ = [
    "ActuatorLimits",
    "ControllerOutput",
    "DisturbanceObserver",
    "Feedforward",
    "IgnitionPath",
    "Mode",
    "TorqueController",
]
