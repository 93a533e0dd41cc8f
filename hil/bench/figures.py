"""The running figures of a bench run: what it counts stroke by stroke, in fixed memory.

A soak of 10⁶ strokes keeps no series: the commands' limits and steps, the recovery after
each fault and the tracking error are counted as they happen.
"""

from __future__ import annotations

from collections.abc import Sequence

from ecu.columns import StrokeCodes
from ecu.control import ControllerOutput, Mode
from ecu.errors import ConfigError
from hil.config import HilConfig
from hil.faults import FaultSpec


class FaultBook:
    """What the bench counts about the faults it injects: the commands the ECU made (for
    the limits), the modes (for recovery), exceptions that escaped a node, as running figures
    (a soak of 10⁶ strokes needs no series); with ``keep`` the mode of each stroke, a byte."""

    def __init__(self, cfg: HilConfig, faults: Sequence[FaultSpec], *, keep: bool) -> None:
        a = cfg.actuator
        self.lo, self.hi, self.rate = a.air_min_mg, a.air_max_mg, a.rate_max_mg
        self.out_of_limits = 0
        self.exceptions = 0
        self.worst_step = 0.0
        self._last: float | None = None
        self.keep = keep
        self.modes = StrokeCodes()
        self.faults = tuple(faults)
        self.recovery = [0] * len(self.faults)
        self._recovered = [False] * len(self.faults)
        self._run = [0] * len(self.faults)
        self.worst_in = [0.0] * len(self.faults)

    def commands(self, outputs: tuple[ControllerOutput, ...], k: int) -> None:
        """The ECU's outputs at the plant's stroke ``k`` (the clock of the fault windows)."""
        for out in outputs:
            u, mode = out.air_command, out.mode
            step = abs(u - self._last) if self._last is not None else 0.0
            self.worst_step = max(self.worst_step, step)
            bad = not (self.lo - 1e-9 <= u <= self.hi + 1e-9) or step > self.rate + 1e-9
            self.out_of_limits += bad
            self._last = u
            if self.keep:
                self.modes[k] = int(mode)
            for i, f in enumerate(self.faults):
                if f.rate is not None:  # the longest run out of observer mode
                    self._run[i] = 0 if mode is Mode.OBSERVER_ACTIVE else self._run[i] + 1
                    self.recovery[i] = max(self.recovery[i], self._run[i])
                    self.worst_in[i] = max(self.worst_in[i], step)
                    continue
                if k < f.start or self._recovered[i]:
                    continue
                self.worst_in[i] = max(self.worst_in[i], step)
                if k >= f.end and mode is Mode.OBSERVER_ACTIVE:
                    self._recovered[i] = True
                    self.recovery[i] = k - f.end

    def gap(self) -> None:
        """Commands were missed here (not seen on the bus): no step is measured across."""
        self._last = None

    def close(self, strokes: int) -> None:
        """Faults whose recovery the run did not see end count to the end of the run."""
        for i, f in enumerate(self.faults):
            if f.rate is None and not self._recovered[i] and f.end < strokes:
                self.recovery[i] = strokes - f.end

    def per_kind(self, values: Sequence[float]) -> dict[str, float]:
        """The largest of ``values`` (one per fault) of each fault kind."""
        out: dict[str, float] = {}
        for f, v in zip(self.faults, values, strict=True):
            out[f.kind] = max(out.get(f.kind, 0.0), v)
        return out


class Tracking:
    """Running rms and peak of torque − reference after ``settle`` strokes, N·m."""

    def __init__(self, settle: int) -> None:
        self.settle, self.n, self.sum_sq, self.peak = settle, 0, 0.0, 0.0

    def add(self, k: int, error: float) -> None:
        """The tracking error of stroke ``k``, N·m."""
        if k >= self.settle:
            self.n += 1
            self.sum_sq += error * error
            self.peak = max(self.peak, abs(error))

    def figures(self) -> dict[str, float]:
        """``rms_error`` and ``peak_error`` (a one-line error: no stroke after the settling)."""
        if self.n == 0:
            raise ConfigError(
                f"scenario.settle_strokes = {self.settle} leaves no strokes to evaluate: "
                "run more strokes"
            )
        return {"rms_error": (self.sum_sq / self.n) ** 0.5, "peak_error": self.peak}
