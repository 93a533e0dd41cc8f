"""The fast ignition path of the torque structure: spark retard beside the air path.

A production ECU splits the torque request in two (Bosch ME7: ``mibas_w`` − ``mifa_w``):
a slow *air* torque that the throttle prepares and a fast *ignition* torque that spark
retard takes away within one combustion. The paper leaves its fast torque drops to spark
timing (§4.2); this module is that second path, pure like the rest of the core.

Per crank event k the ignition path

* divides the measured torque of segment k by the spark efficiency it commanded for that
  combustion, so the observer sees the air path alone (an intended retard is no
  disturbance);
* decides the spark efficiency of the combustion ``k + δ`` (δ = ``spark.delay``),
  ``η_sp = r[k+δ] / T̂_air[k+δ]`` clamped to ``[η_sp,min, 1]``, with ``T̂_air`` the nominal
  model's prediction of the torque the air already in the cylinders will give
  (:meth:`ecu.control.observer.DisturbanceObserver.predict`).

η_sp never exceeds 1 (the base spark is the best the engine has), so the ignition path only
ever reduces torque, in every mode; a missing ignition command means η_sp = 1 at the
engine, the safe side.
"""

from __future__ import annotations

import math
from collections import deque


class IgnitionPath:
    """The state of the ignition path between crank events.

    Parameters
    ----------
    efficiency_min : float
        η_sp,min, the lowest spark efficiency commanded, –.
    delay : int
        δ: the command decided at event k is for the combustion of segment ``k + δ``.
    horizon : int
        How far ahead the controller is fed the reference (``d + λ`` with preview, 0
        without), strokes: the reference of stroke ``k + δ`` was fed ``horizon − δ``
        strokes before; without that much preview the latest reference is used.
    """

    def __init__(self, efficiency_min: float, delay: int, horizon: int) -> None:
        if not 0.0 < efficiency_min <= 1.0:
            raise ValueError(f"spark efficiency_min must lie in (0, 1], got {efficiency_min}")
        if delay < 1:
            raise ValueError(f"spark delay must be at least 1 stroke, got {delay}")
        self.efficiency_min = efficiency_min
        self.delay = delay
        self.horizon = horizon
        self._lag = max(0, horizon - delay)
        self.reset(0.0)

    def reset(self, reference: float) -> None:
        """No retard pending (η_sp = 1 for the next δ combustions); the references held at
        ``reference`` (N·m)."""
        self._pending: deque[float] = deque([1.0] * self.delay, maxlen=self.delay)
        self._refs: deque[float] = deque([reference] * (self._lag + 1), maxlen=self._lag + 1)

    @property
    def pending(self) -> tuple[float, ...]:
        """η_sp commanded for the next δ combustions, oldest first."""
        return tuple(self._pending)

    def measured(self) -> float:
        """The η_sp commanded for the combustion measured now (segment k); call once per
        crank event, before :meth:`decide`."""
        return self._pending[0]

    def target_reference(self, reference: float) -> float:
        """Take the reference fed at event k; return the one for stroke ``k + δ``, N·m."""
        self._refs.append(reference)
        return self._refs[0]

    def decide(self, reference: float, air_torque: float) -> tuple[float, bool]:
        """η_sp of the combustion ``k + δ`` and whether η_sp,min limited it.

        Parameters
        ----------
        reference : float
            Torque wanted from that combustion, N·m.
        air_torque : float
            T̂_air: the torque its charge will give at base spark, N·m.

        Returns
        -------
        efficiency : float
            ``r / T̂_air`` clamped to ``[η_sp,min, 1]``; 1 when ``T̂_air`` is not a positive
            number (nothing to take away).
        limited : bool
            The clamp at η_sp,min acted (the air gives more than the spark can take away).
        """
        if not (math.isfinite(air_torque) and air_torque > 0.0 and math.isfinite(reference)):
            eta, limited = 1.0, False
        else:
            raw = reference / air_torque
            limited = raw < self.efficiency_min
            eta = 1.0 if raw >= 1.0 else max(raw, self.efficiency_min)
        self._pending.append(eta)
        return eta, limited
