"""Sensors of the nonlinear plant: indicated torque and air masses, with lag and noise.

* **Indicated torque** per segment, as obtained by integrating in-cylinder pressure (the
  paper's measurement, §1 and §5.2): no lag (the integral is complete at the end of the
  segment), white Gaussian noise with an rms of ``torque_noise_rel`` of the value plus an
  absolute floor ``torque_noise_abs_nm`` (quantisation, pegging error).
* **Air masses** per segment — the throttle air (a hot-film air-mass meter) and the
  cylinder air (speed-density from the manifold pressure sensor, used by the AFR
  regulator): a first-order lag with time constant τ, discretised per segment as
  ``y[k] = a·y[k−1] + (1−a)·x[k]`` with ``a = exp(−T_seg/τ)``, plus relative white noise
  on the output (not inside the lag).

Every sensor draws from its own :class:`numpy.random.Generator`, spawned from
``numpy.random.default_rng(seed)``, so a run is reproducible from the seed and adding a
sensor does not change the others' noise. A noise level of 0 draws nothing and returns the
value exactly; τ = 0 means no lag.

The plant reads its sensors through the :class:`Measurement` protocol: :class:`SensorSuite`
(seeded noise and lag) or :class:`IdealSensors` (the true values, exactly).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from pydantic import Field

from ecu.section import Section


class SensorParams(Section):
    """Sensor noise and lag.

    Attributes
    ----------
    seed : int
        Seed of ``numpy.random.default_rng``.
    torque_noise_rel : float
        rms noise of the indicated torque, fraction of the value, –.
    torque_noise_abs_nm : float
        Absolute rms noise floor of the indicated torque, N·m.
    maf_tau_s : float
        Time constant of the throttle-air (air-mass meter) measurement, s.
    maf_noise_rel : float
        rms noise of the throttle-air measurement, fraction of the value, –.
    cyl_air_tau_s : float
        Time constant of the cylinder-air (manifold-pressure) measurement, s.
    cyl_air_noise_rel : float
        rms noise of the cylinder-air measurement, fraction of the value, –.
    """

    seed: int = Field(0, ge=0, description="seed of numpy.random.default_rng")
    torque_noise_rel: float = Field(0.01, ge=0.0, le=1.0, description="torque noise, rel. rms")
    torque_noise_abs_nm: float = Field(0.2, ge=0.0, le=100.0, description="torque floor, N·m")
    maf_tau_s: float = Field(0.010, ge=0.0, le=10.0, description="air-mass meter lag, s")
    maf_noise_rel: float = Field(0.01, ge=0.0, le=1.0, description="throttle-air noise, rel.")
    cyl_air_tau_s: float = Field(0.003, ge=0.0, le=10.0, description="MAP-based air lag, s")
    cyl_air_noise_rel: float = Field(0.005, ge=0.0, le=1.0, description="cylinder-air noise")

    @classmethod
    def ideal(cls, seed: int = 0) -> SensorParams:
        """Noise-free sensors without lag."""
        return cls(
            seed=seed,
            torque_noise_rel=0.0,
            torque_noise_abs_nm=0.0,
            maf_tau_s=0.0,
            maf_noise_rel=0.0,
            cyl_air_tau_s=0.0,
            cyl_air_noise_rel=0.0,
        )

    @property
    def is_ideal(self) -> bool:
        """True if every sensor returns its input exactly."""
        return (
            self.torque_noise_rel == 0.0
            and self.torque_noise_abs_nm == 0.0
            and self.maf_tau_s == 0.0
            and self.maf_noise_rel == 0.0
            and self.cyl_air_tau_s == 0.0
            and self.cyl_air_noise_rel == 0.0
        )


class TorqueSensor:
    """Indicated torque per segment from in-cylinder pressure.

    The noise sample of the *next* segment is drawn in advance so that
    :meth:`peek` (the plant's ``peek_torque``) and the following :meth:`measure` agree.

    Parameters
    ----------
    noise_rel : float
        rms noise, fraction of the value, –.
    noise_abs : float
        rms noise floor, N·m.
    rng : numpy.random.Generator
        Source of the noise.
    """

    def __init__(self, noise_rel: float, noise_abs: float, rng: np.random.Generator) -> None:
        self.noise_rel = noise_rel
        self.noise_abs = noise_abs
        self._rng = rng
        self._z = self._draw()

    def _draw(self) -> float:
        if self.noise_rel == 0.0 and self.noise_abs == 0.0:
            return 0.0
        return float(self._rng.standard_normal())

    def _apply(self, true_nm: float) -> float:
        if self._z == 0.0:
            return true_nm
        sigma = math.hypot(self.noise_rel * true_nm, self.noise_abs)
        return true_nm + sigma * self._z

    def peek(self, true_nm: float) -> float:
        """What :meth:`measure` will return for ``true_nm`` (N·m), without consuming noise."""
        return self._apply(true_nm)

    def measure(self, true_nm: float) -> float:
        """Measured indicated torque of the segment whose true value is ``true_nm``, N·m."""
        value = self._apply(true_nm)
        self._z = self._draw()
        return value


class AirSensor:
    """Air mass per segment through a first-order lag, with relative noise.

    Parameters
    ----------
    tau_s : float
        Time constant, s (0: no lag).
    noise_rel : float
        rms noise, fraction of the value, –.
    rng : numpy.random.Generator
        Source of the noise.
    initial_mg : float
        Initial (steady) reading, mg.
    """

    def __init__(
        self, tau_s: float, noise_rel: float, rng: np.random.Generator, initial_mg: float = 0.0
    ) -> None:
        self.tau_s = tau_s
        self.noise_rel = noise_rel
        self._rng = rng
        self._state = initial_mg

    def reset(self, value_mg: float) -> None:
        """Settle the lag at ``value_mg`` (steady state), mg."""
        self._state = value_mg

    @property
    def state_mg(self) -> float:
        """Noise-free lagged value, mg."""
        return self._state

    def measure(self, true_mg: float, segment_s: float) -> float:
        """Reading for a segment of duration ``segment_s`` (s) whose true air is ``true_mg``.

        Returns
        -------
        float
            Lagged value plus noise, mg.
        """
        if self.tau_s > 0.0:
            a = math.exp(-segment_s / self.tau_s)
            self._state = a * self._state + (1.0 - a) * true_mg
        else:
            self._state = true_mg
        if self.noise_rel == 0.0:
            return self._state
        return self._state * (1.0 + self.noise_rel * float(self._rng.standard_normal()))


class SensorSuite:
    """The plant's three sensors, seeded from one seed.

    Parameters
    ----------
    params : SensorParams
        Noise, lag and seed.
    """

    def __init__(self, params: SensorParams) -> None:
        self.params = params
        self.reset(0.0, 0.0)

    def reset(self, throttle_air_mg: float, cylinder_air_mg: float) -> None:
        """Re-seed the noise and settle the air lags at the given steady readings (mg)."""
        p = self.params
        r_torque, r_maf, r_cyl = np.random.default_rng(p.seed).spawn(3)
        self.torque = TorqueSensor(p.torque_noise_rel, p.torque_noise_abs_nm, r_torque)
        self.throttle_air = AirSensor(p.maf_tau_s, p.maf_noise_rel, r_maf, throttle_air_mg)
        self.cylinder_air = AirSensor(p.cyl_air_tau_s, p.cyl_air_noise_rel, r_cyl, cylinder_air_mg)

    # -- Measurement --------------------------------------------------------------------
    def peek_torque(self, true_nm: float) -> float:
        """What :meth:`measure_torque` will return for ``true_nm`` (N·m)."""
        return self.torque.peek(true_nm)

    def measure_torque(self, true_nm: float) -> float:
        """Measured indicated torque of a segment, N·m."""
        return self.torque.measure(true_nm)

    def measure_throttle_air(self, true_mg: float, segment_s: float) -> float:
        """Air-mass meter reading of a segment of ``segment_s`` s, mg."""
        return self.throttle_air.measure(true_mg, segment_s)

    def measure_cylinder_air(self, true_mg: float, segment_s: float) -> float:
        """Speed-density cylinder-air reading of a segment of ``segment_s`` s, mg."""
        return self.cylinder_air.measure(true_mg, segment_s)


class Measurement(Protocol):
    """What a plant's sensors report of the true values (:class:`SensorSuite` is one)."""

    def reset(self, throttle_air_mg: float, cylinder_air_mg: float) -> None:
        """Re-seed and settle at the given steady readings (mg)."""
        ...

    def peek_torque(self, true_nm: float) -> float:
        """What :meth:`measure_torque` will return for ``true_nm`` (N·m)."""
        ...

    def measure_torque(self, true_nm: float) -> float:
        """Measured indicated torque of a segment, N·m."""
        ...

    def measure_throttle_air(self, true_mg: float, segment_s: float) -> float:
        """Throttle-air reading of a segment of ``segment_s`` s, mg."""
        ...

    def measure_cylinder_air(self, true_mg: float, segment_s: float) -> float:
        """Cylinder-air reading of a segment of ``segment_s`` s, mg."""
        ...


class IdealSensors:
    """Perfect sensors: every reading is the true value (what a :class:`SensorSuite` with
    :meth:`SensorParams.ideal` returns, without its generators)."""

    def reset(self, throttle_air_mg: float, cylinder_air_mg: float) -> None:
        """Nothing to settle."""

    def peek_torque(self, true_nm: float) -> float:
        """``true_nm``, N·m."""
        return true_nm

    def measure_torque(self, true_nm: float) -> float:
        """``true_nm``, N·m."""
        return true_nm

    def measure_throttle_air(self, true_mg: float, segment_s: float) -> float:
        """``true_mg``, mg."""
        return true_mg

    def measure_cylinder_air(self, true_mg: float, segment_s: float) -> float:
        """``true_mg``, mg."""
        return true_mg
