"""Throttle-air actuator limits: range and rate, in mg of air per stroke."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ActuatorLimits:
    """Range and rate limit of the air command.

    Attributes
    ----------
    air_min, air_max : float
        Range, mg per 180° segment.
    rate_max : float
        Largest change between consecutive strokes, mg.

    Examples
    --------
    >>> from ecu.control import ActuatorLimits
    >>> limits = ActuatorLimits(air_min=20.0, air_max=800.0, rate_max=50.0)
    >>> limits.apply(1000.0, previous=300.0), limits.apply(310.0, previous=300.0)
    ((350.0, True), (310.0, False))
    >>> limits.clamp(float("nan"))
    20.0
    """

    air_min: float
    air_max: float
    rate_max: float

    def clamp(self, air: float) -> float:
        """The air within ``[air_min, air_max]`` nearest to ``air`` (NaN: ``air_min``): where
        the rate limit starts from, whatever air the engine had."""
        if not air > self.air_min:
            return self.air_min
        return self.air_max if air > self.air_max else air

    def apply(self, desired: float, previous: float) -> tuple[float, bool]:
        """The command closest to ``desired`` that the actuator can follow.

        A non-finite ``desired`` (which a healthy loop never produces) holds ``previous``.

        Returns
        -------
        command : float
            Inside ``[air_min, air_max]`` and within ``rate_max`` of ``previous`` (when
            ``previous`` itself is in range).
        limited : bool
            True if the desired value was changed.
        """
        if not math.isfinite(desired):
            desired = previous
        # max()/min() spelt out (the same result, NaN included: max(a, b) is b only if
        # b > a), at a third of the builtins' cost.
        air_min = self.air_min
        air_max = self.air_max
        lo = previous - self.rate_max
        if not lo > air_min:
            lo = air_min
        hi = previous + self.rate_max
        if not hi < air_max:
            hi = air_max
        if lo > hi:  # previous outside the range: the range wins
            lo, hi = air_min, air_max
        command = lo if lo > desired else desired
        if hi < command:
            command = hi
        return command, command != desired
