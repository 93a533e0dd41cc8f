"""The hot path's plain Python computes what the straightforward forms compute.

* ``ActuatorLimits.apply`` without ``min``/``max`` gives their results, NaN and ±0 included;
* ``ReferenceSchedule`` with its sorted targets answers as a scan of every request;
* a ``Deferred`` frame packs once, when read, the frame an eager pack makes, and the ECU's
  status is packed after its command is handed to ``send``;
* the E2E calls with the library's defaults (``ecu.bus.plans``) give the bytes and verdicts
  of the keyword calls.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import e2e.p01
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EcuStatus, ThrottleAirCommand
from ecu.bus.plans import p01_checker, p01_protector
from ecu.control.limits import ActuatorLimits
from ecu.node import ReferenceSchedule
from ecu.node.step import Deferred

finite = st.floats(-1e6, 1e6, allow_nan=False)


def _apply_builtins(lim: ActuatorLimits, desired: float, previous: float) -> tuple[float, bool]:
    if not math.isfinite(desired):
        desired = previous
    lo = max(lim.air_min, previous - lim.rate_max)
    hi = min(lim.air_max, previous + lim.rate_max)
    if lo > hi:
        lo, hi = lim.air_min, lim.air_max
    command = min(max(desired, lo), hi)
    return command, command != desired


def _same(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def test_limits_without_min_max_are_the_builtins():
    special = [0.0, -0.0, 20.0, 900.0, 19.999, 900.001, 50.0, math.nan, math.inf, -math.inf]
    rng = np.random.default_rng(3)
    values = special + rng.uniform(-200.0, 1200.0, 40).tolist()
    for lim in (
        ActuatorLimits(20.0, 900.0, 50.0),
        ActuatorLimits(0.0, 0.0, 0.0),
        ActuatorLimits(-0.0, 1.0, math.inf),
    ):
        for d, p in itertools.product(values, values):
            got, want = lim.apply(d, p), _apply_builtins(lim, d, p)
            assert _same(got[0], want[0]) and got[1] == want[1], (lim, d, p)


class _ScanSchedule:
    """The schedule as it was: every request scanned."""

    def __init__(self, lo: float, hi: float, rate: float) -> None:
        self.requests: dict[int, float] = {}
        self.lo, self.hi, self.rate = lo, hi, rate
        self.missed = self.limited = 0

    def put(self, target: int, torque: float) -> None:
        value = min(max(torque, self.lo), self.hi)
        before = [t for t in self.requests if t < target]
        if before:
            t0 = max(before)
            prev = self.requests[t0]
            step = self.rate * (target - t0)
            value = min(max(value, prev - step), prev + step)
        if value != torque:
            self.limited += 1
        self.requests[target] = value

    def get(self, target: int) -> tuple[float | None, bool]:
        older = [t for t in self.requests if t < target]
        hold = max(older) if older else None
        for t in older:
            if t != hold:
                del self.requests[t]
        if target in self.requests:
            return self.requests[target], True
        if hold is not None:
            self.missed += 1
            return self.requests[hold], False
        return None, False


@settings(max_examples=80, deadline=None)
@given(
    ops=st.lists(
        st.tuples(st.booleans(), st.integers(-5, 40), st.floats(-500.0, 500.0)),
        min_size=1,
        max_size=80,
    )
)
def test_sorted_schedule_answers_as_the_scan(ops):
    fast = ReferenceSchedule(lo=-300.0, hi=300.0, rate=25.0)
    slow = _ScanSchedule(-300.0, 300.0, 25.0)
    for is_put, target, torque in ops:
        if is_put:
            fast.put(target, torque)
            slow.put(target, torque)
        else:
            assert fast.get(target) == slow.get(target)
        assert fast.requests == slow.requests
    assert (fast.missed, fast.limited) == (slow.missed, slow.limited)
    fast.rebase(100)  # the requests move with the stroke count, and stay sorted
    assert fast.requests == {t + 100: v for t, v in slow.requests.items()}
    for target in (0, 20, 45):
        assert fast.get(target + 100) == slow.get(target)
    fast.put(150, 1.0)
    slow.put(50, 1.0)
    assert fast.requests == {t + 100: v for t, v in slow.requests.items()}


def test_deferred_status_packs_once_when_read_as_an_eager_pack_would():
    eager, lazy = FrameCodec(), FrameCodec()
    frames = [EcuStatus(k, 0.5 * k, k % 3, 0) for k in range(20)]
    calls: list[EcuStatus] = []

    def pack(f: EcuStatus) -> Any:
        calls.append(f)
        return lazy.pack(f)

    outs = [Deferred(pack, f, 7) for f in frames]
    assert calls == []  # nothing packed before it is read
    assert all(o.t_ref_ns == 7 for o in outs)
    for o, f in zip(outs, frames, strict=True):
        m = eager.pack(f)
        assert bytes(o.msg.data) == bytes(m.data) and o.msg.arbitration_id == m.arbitration_id
        assert o.msg is o.msg  # packed once
    assert len(calls) == len(frames)
    with pytest.raises(AttributeError):
        outs[0].msg = None  # type: ignore[misc]  (read-only)


def test_ecu_packs_its_status_after_the_command_is_sent():
    from ecu.bus.frames import EngineAir, EngineTorque, TorqueRequest
    from ecu.node import EcuApplication
    from hil.config import load_config

    cfg = load_config()
    plant, app = FrameCodec(), EcuApplication(cfg, FrameCodec(), keep_log=False)
    status_id, command_id = app.codec.frame_id(EcuStatus), app.codec.frame_id(ThrottleAirCommand)
    packed: list[int] = []
    pack = app.codec.pack
    app.codec.pack = lambda f: (packed.append(plant.frame_id(type(f))), pack(f))[1]  # type: ignore[method-assign]
    steps = []
    for k in range(30):
        app.on_message(plant.pack(TorqueRequest(k + cfg.preview_horizon, 100.0)), k)
        app.on_message(plant.pack(EngineTorque(k, 100.0, 1)), k)
        steps.append(app.on_message(plant.pack(EngineAir(k, 250.0, 1500.0)), k))
    assert status_id not in packed  # every step returned: no status packed yet
    counters = []
    for step in steps:
        ids = [o.msg.arbitration_id for o in step.frames]  # read in order, as a runner does
        assert ids == [command_id, status_id]
        counters.append(plant.decode(step.frames[1].msg).counter)  # E2E alive counter
    assert counters == [k % 15 for k in range(30)]  # packed in stroke order, once each
    assert app.report().frames_sent == {"ThrottleAirCommand": 30, "EcuStatus": 30}
    assert app.report().modes["OBSERVER_ACTIVE"] == 30


def test_p01_calls_with_the_defaults_are_the_keyword_calls():
    rng = np.random.default_rng(14)
    for _ in range(3000):
        data = bytearray(rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
        data_id = int(rng.integers(0, 1 << 16))
        ctr = int(rng.integers(0, 16))  # 15 too: the invalid counter of a fault
        for offset in (0, 2):
            kw, ours = bytearray(data), bytearray(data)
            kw[offset + 1] = (kw[offset + 1] & 0xF0) | ctr
            e2e.p01.e2e_p01_protect(
                kw, data_id, data_id_mode=0, offset=offset, increment_counter=False
            )
            p01_protector(offset)(ours, data_id, ctr)
            assert ours == kw
            for buf in (kw, data):  # a protected frame and (mostly) a corrupt one
                want = e2e.p01.e2e_p01_check(buf, data_id, data_id_mode=0, offset=offset)
                assert p01_checker(offset)(buf, data_id) is want
