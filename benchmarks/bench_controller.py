"""Cost of one controller step and of the per-stroke filter against the batch path.

Figures are µs per stroke (minimum over repeats of the mean within one repeat, measured with
``time.perf_counter_ns``) and ratios within one run; the budget is one stroke at 8000 rpm
(3.75 ms), at 1500 rpm it is 20 ms.
"""

from __future__ import annotations

import time

import numpy as np

from ecu.control import TorqueController
from ecu.lti import LinearFilter
from hil.config import load_config


def _best(fn, n: int, repeats: int = 7) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn(n)
        best = min(best, (time.perf_counter_ns() - t0) / n / 1000.0)
    return best


def run() -> dict[str, float]:
    cfg = load_config()
    ctrl = TorqueController.from_config(cfg)
    ctrl.reset(100.0)

    def steps(n: int) -> None:
        for k in range(n):
            ctrl.step(k, 100.0 + (k % 7), 100.0, air=260.0)

    inv = LinearFilter(cfg.nominal.dem().inverse_tf())
    x = np.random.default_rng(0).normal(size=20_000)

    def per_stroke(n: int) -> None:
        for v in x[:n]:
            inv.step(float(v))

    def batch(n: int) -> None:
        inv.filter(x[:n])

    out = {
        "controller_step_us": _best(steps, 5000),
        "filter_step_us": _best(per_stroke, 20_000),
        "filter_batch_us_per_sample": _best(batch, 20_000),
    }
    out["step_share_of_8000rpm_stroke"] = out["controller_step_us"] / 3750.0
    out["batch_speedup"] = out["filter_step_us"] / out["filter_batch_us_per_sample"]
    return out


if __name__ == "__main__":
    for k, v in run().items():
        print(f"{k:32s} {v:10.4f}")
