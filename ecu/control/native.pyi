"""Types of the compiled :mod:`ecu.control.native` (its source is ``native.pyx``)."""

from ecu.control.controller import ControllerOutput, Mode, TorqueController
from ecu.control.limits import ActuatorLimits
from ecu.model import DemParameters

class NativeController:
    reference: TorqueController
    nominal: DemParameters
    limits: ActuatorLimits
    spark: None
    transport_delay: int
    reengage_strokes: int
    limp_air: float
    observer_enabled: bool
    restart_after: int
    restarts: int
    def __init__(self, reference: TorqueController) -> None: ...
    def reset(
        self, torque: float, air: float | None = None, mode: Mode = Mode.OBSERVER_ACTIVE
    ) -> None: ...
    @property
    def mode(self) -> Mode: ...
    @property
    def last_command(self) -> float: ...
    def state(self) -> dict[str, object]: ...
    def step(
        self,
        k: int,
        torque: float | None,
        reference: float,
        *,
        air: float | None = None,
        mode: Mode = Mode.OBSERVER_ACTIVE,
    ) -> ControllerOutput: ...
