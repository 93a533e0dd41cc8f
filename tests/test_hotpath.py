"""The hot path's fast forms compute what the plain forms compute (issue 14).

* ``LinearFilter``'s unrolled step gives the very floats of the loop it replaced;
* ``ActuatorLimits.apply`` without ``min``/``max`` gives their results, NaN and ±0 included;
* ``ReferenceSchedule`` with its sorted targets answers as the scan it replaced;
* ``frozen_builder`` builds the instance the class builds;
* a deferred ``Outgoing`` packs once, when read, the frame an eager pack makes;
* ``FrameSupervisor.close`` is ``tick``, ``age`` and ``spoof_suspected``;
* the E2E calls without keywords (the codec's generated packer and its check) give the bytes
  and verdicts of the keyword calls, and the packer's ``can.Message`` is the general path's.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import can
import e2e.p01
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EcuStatus, ThrottleAirCommand
from ecu.control import ControllerOutput, Mode
from ecu.control.limits import ActuatorLimits
from ecu.frozen import frozen_builder
from ecu.lti import LinearFilter, TransferFunction
from ecu.node import ReferenceSchedule
from ecu.node.step import EcuStep, Outgoing, deferred
from ecu.supervision import FrameSupervisor

finite = st.floats(-1e6, 1e6, allow_nan=False)


def _loop_step(b: list[float], a: list[float], s: list[float], x: float) -> float:
    """The loop ``LinearFilter.step`` was before it was unrolled."""
    n = len(s)
    y = b[0] * x + (s[0] if n else 0.0)
    for i in range(n - 1):
        s[i] = b[i + 1] * x - a[i + 1] * y + s[i + 1]
    if n:
        s[n - 1] = b[n] * x - a[n] * y
    return y


@settings(max_examples=60, deadline=None)
@given(
    num=st.lists(st.floats(-2, 2), min_size=1, max_size=7),
    den_tail=st.lists(st.floats(-0.9, 0.9), min_size=0, max_size=6),
    x=st.lists(finite, min_size=1, max_size=60),
    zi_scale=st.floats(-3, 3),
)
def test_unrolled_filter_is_the_loop_bit_for_bit(num, den_tail, x, zi_scale):
    f = LinearFilter(TransferFunction(num, [1.0, *den_tail]))
    n = f.tf.order
    zi = (zi_scale * np.arange(1, n + 1, dtype=float)).tolist()
    f.reset(zi)
    b = np.zeros(n + 1)
    a = np.zeros(n + 1)
    b[: len(f.tf.num)] = f.tf.num
    a[: len(f.tf.den)] = f.tf.den
    s = list(zi)
    for v in x:
        assert f.peek(v) == b[0] * v + (s[0] if n else 0.0)
        assert f.step(v) == _loop_step(b.tolist(), a.tolist(), s, v)  # exactly
    assert f.state.tolist() == s


def test_filter_state_survives_reset_and_copy():
    import copy

    f = LinearFilter(TransferFunction([0.3], [1.0, -0.7]))
    step = f.step  # bound once by the observer: a reset must not replace it
    f.reset_steady(2.0)
    assert step(2.0) == pytest.approx(2.0)
    g = copy.deepcopy(f)
    step(5.0)
    assert g.state.tolist() != f.state.tolist()  # the copy has its own state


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


@pytest.mark.parametrize("cls", [ControllerOutput, Outgoing, EcuStep, ThrottleAirCommand])
def test_frozen_builder_builds_what_the_class_builds(cls: type) -> None:
    build = frozen_builder(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    values: list[Any] = [(i, name) for i, name in enumerate(names)]
    made, plain = build(*values), cls(*values)
    assert type(made) is cls and made == plain and hash(made) == hash(plain)
    assert repr(made) == repr(plain)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(made, names[0], 1)


def test_frozen_builder_refuses_what_it_cannot_build() -> None:
    with pytest.raises(TypeError):
        frozen_builder(int)
    bad = dataclasses.make_dataclass(
        "Bad", [("a", int, dataclasses.field(kw_only=True))], frozen=True, slots=True
    )
    with pytest.raises(TypeError):
        frozen_builder(bad)


def test_deferred_status_packs_once_when_read_as_an_eager_pack_would():
    eager, lazy = FrameCodec(), FrameCodec()
    frames = [EcuStatus(k, 0.5 * k, k % 3, 0) for k in range(20)]
    calls: list[EcuStatus] = []

    def pack(f: EcuStatus) -> Any:
        calls.append(f)
        return lazy.pack(f)

    outs = [deferred(pack, f, 7) for f in frames]
    assert calls == []  # nothing packed before it is read
    assert all(isinstance(o, Outgoing) and o.t_ref_ns == 7 for o in outs)
    for o, f in zip(outs, frames, strict=True):
        m = eager.pack(f)
        assert bytes(o.msg.data) == bytes(m.data) and o.msg.arbitration_id == m.arbitration_id
        assert o.msg is o.msg  # packed once
    assert len(calls) == len(frames)
    with pytest.raises(dataclasses.FrozenInstanceError):
        outs[0].msg = None  # type: ignore[misc]
    # The command an ECU step sends first is packed at once; its status only when read.
    assert eager.pack(ThrottleAirCommand(1, 100.0, int(Mode.OBSERVER_ACTIVE))) is not None


def test_supervisor_close_is_tick_age_and_spoof():
    names = {"EngineTorque": 3, "EngineAir": 3, "TorqueRequest": 5}
    a, b = FrameSupervisor(names), FrameSupervisor(names)
    for k in range(12):
        flags, age, spoof = a.close(k, "TorqueRequest")
        assert flags == int(b.tick(k))
        assert age == b.age("TorqueRequest", k) and spoof == b.spoof_suspected()
    assert flags != 0  # the timeouts fired: nothing was received


def test_ecu_packs_its_status_after_the_command_is_sent():
    from ecu.bus.frames import EngineAir, EngineTorque, TorqueRequest
    from ecu.node import EcuApplication
    from hil.config import load_config

    cfg = load_config()
    plant, app = FrameCodec(), EcuApplication(cfg, FrameCodec(), keep_log=False)
    status_id, command_id = app.codec.frame_id(EcuStatus), app.codec.frame_id(ThrottleAirCommand)
    packed: list[int] = []
    pack = app._pack
    app._pack = lambda f: (packed.append(plant.frame_id(type(f))), pack(f))[1]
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


_MESSAGE_SLOTS = [n for n in can.Message.__slots__ if n != "__weakref__"]


def test_p01_positional_calls_are_the_keyword_calls():
    from ecu.bus.codec import _p01_checker

    rng = np.random.default_rng(14)
    for _ in range(3000):
        data = bytearray(rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
        data_id = int(rng.integers(0, 1 << 16))
        ctr = int(rng.integers(0, 15))
        kw, pos = bytearray(data), bytearray(data)
        kw[1] = (kw[1] & 0xF0) | ctr
        e2e.p01.e2e_p01_protect(kw, data_id, data_id_mode=0, offset=0, increment_counter=False)
        pos[1] = (pos[1] & 0xF0) | (ctr - 1 if ctr else 14)  # the default increments it
        e2e.p01.e2e_p01_protect(pos, data_id)
        assert pos == kw
        for buf in (kw, data):  # a protected frame and (mostly) a corrupt one
            want = e2e.p01.e2e_p01_check(buf, data_id, data_id_mode=0, offset=0)
            assert _p01_checker(0)(buf, data_id) is want
            want2 = e2e.p01.e2e_p01_check(buf, data_id, data_id_mode=0, offset=2)
            assert _p01_checker(2)(buf, data_id) is want2


def test_generated_packer_is_the_general_encode_slot_for_slot():
    from ecu.bus.frames import EngineAir, EngineTorque, IgnitionCommand, TorqueRequest

    fast, general = FrameCodec(), FrameCodec()
    frames = [
        ThrottleAirCommand(7, 312.5, int(Mode.OBSERVER_ACTIVE)),
        EcuStatus(9, -3.25, 5, 1),
        EngineTorque(70000, 123.4, 3),
        EngineAir(11, 250.0, 1500.0),
        TorqueRequest(12, 99.5),
        IgnitionCommand(13, 0.93, 2),
    ]
    for frame in frames:
        spec = fast._by_name[frame.NAME]
        assert spec.packer is not None  # the generated path is the one under test
        for ctr in range(31):  # two wraps of the alive counter
            m = fast.pack(frame)
            lay = general._spec(frame.NAME).layout
            assert lay is not None
            g = general._encode(general._spec(frame.NAME), lay.to_signals(frame), ctr % 15)
            got = {n: getattr(m, n) for n in _MESSAGE_SLOTS}
            assert got == {n: getattr(g, n) for n in _MESSAGE_SLOTS}, (frame, ctr)
