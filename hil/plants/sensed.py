"""A plant seen through a torque sensor: the DEM plant with in-cylinder-pressure noise.

The DEM plant reports the true indicated torque. A real engine's comes from integrating
in-cylinder pressure (§1, §5.2), with white noise of a fraction of the value and an absolute
floor (:class:`hil.plants.sensors.TorqueSensor`, the nonlinear plant's own sensor model).
:class:`SensedPlant` puts that sensor between any plant and the bench; the dynamics, the
air and the spark path are the wrapped plant's, untouched.
"""

from __future__ import annotations

import numpy as np

from hil.plants.base import Plant, PlantSample
from hil.plants.sensors import TorqueSensor

__all__ = ["SensedPlant"]


class SensedPlant:
    """``plant`` with its reported torque measured by a noisy torque sensor.

    Parameters
    ----------
    plant : Plant
        The engine (its true torque).
    noise_rel : float
        rms noise, fraction of the torque, –.
    noise_abs_nm : float
        rms noise floor, N·m.
    seed : int
        Seed of ``numpy.random.default_rng``: a run is reproducible from it.
    """

    def __init__(self, plant: Plant, noise_rel: float, noise_abs_nm: float, seed: int) -> None:
        self.plant = plant
        self.sensor = TorqueSensor(noise_rel, noise_abs_nm, np.random.default_rng(seed))

    @property
    def k(self) -> int:
        """Index of the next segment."""
        return self.plant.k

    def peek_torque(self) -> float:
        """The measured torque the next :meth:`step` will report, N·m."""
        return self.sensor.peek(self.plant.peek_torque())

    def step(self, air_command: float) -> PlantSample:
        """The wrapped plant's segment, its torque as measured."""
        s = self.plant.step(air_command)
        return PlantSample(s.k, self.sensor.measure(s.torque), s.air, s.rpm, s.cylinder)

    def set_spark_efficiency(self, efficiency: float) -> None:
        """η_sp of the next combustion (the wrapped plant's)."""
        self.plant.set_spark_efficiency(efficiency)

    def reset_steady(self, air: float) -> None:
        """Steady state at constant throttle air (mg); the sensor's noise runs on."""
        self.plant.reset_steady(air)

    def steady_air_for_torque(self, torque: float) -> float:
        """Throttle air whose steady true torque is ``torque`` (mg)."""
        return self.plant.steady_air_for_torque(torque)
