"""Fuzzing the receive path and the whole ECU application with hypothesis.

Random frames (any id, length, flags, payload), and structured mutations of a valid stream
(reordered, duplicated, dropped, counter jumps, stroke-index jumps and wraps, garbage
between): no exception, health always defined, every command inside the actuator range and
rate limit. ``make test`` feeds at least 10⁵ random frames; ``ECU_DOB_FUZZ_EXAMPLES=N``
runs N examples of 200 frames each instead of the default 550.
"""

from __future__ import annotations

import functools
import math
import os
import random

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import STROKE_WRAP, EngineAir, EngineTorque, TorqueRequest
from ecu.node import EcuApplication
from ecu.node.step import EcuStep
from ecu.supervision import FaultFlag, FrameSupervisor, StrokeAssembler
from hil.config import load_config

EXAMPLES = int(os.environ.get("ECU_DOB_FUZZ_EXAMPLES", "550"))
FRAMES_PER_EXAMPLE = 200
CFG = load_config()
CODEC = FrameCodec()
MUTATOR = FrameCodec()  # re-encodes a mutated frame (explicit counters)
IDS = [CODEC.frame_id(n) for n in CODEC.message_names()]
FED = {"frames": 0}

_frame = st.builds(
    lambda arb, ext, data, remote, err, dlc: (arb, ext, data, remote, err, dlc),
    st.one_of(st.sampled_from(IDS), st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF)),
    st.booleans(),
    st.binary(min_size=0, max_size=8),
    st.booleans(),
    st.booleans(),
    st.one_of(st.none(), st.integers(0, 15)),
)


def _msg(arb: int, ext: bool, data: bytes, remote: bool, err: bool, dlc: int | None) -> can.Message:
    m = can.Message(
        arbitration_id=arb if ext else arb & 0x7FF,
        is_extended_id=ext,
        data=data,
        is_remote_frame=remote,
        is_error_frame=err,
        check=False,
    )
    if dlc is not None:
        m.dlc = dlc
    return m


class _Limits:
    """The invariants every step of the application must keep."""

    def __init__(self) -> None:
        a = CFG.actuator
        self.lo, self.hi, self.rate = a.air_min_mg, a.air_max_mg, a.rate_max_mg
        self.last: float | None = None

    def check(self, step: EcuStep) -> None:
        assert isinstance(step, EcuStep)
        for out in step.outputs:
            u = out.air_command
            assert math.isfinite(u) and self.lo - 1e-9 <= u <= self.hi + 1e-9
            if self.last is not None:
                assert abs(u - self.last) <= self.rate + 1e-9
            self.last = u
        for o in step.frames:
            assert o.msg.dlc == 8


def _feed(app: EcuApplication, msgs: list[can.Message], limits: _Limits) -> None:
    t = 0
    for m in msgs:
        t += 1_000_000
        limits.check(app.on_message(m, t))
        limits.check(app.on_timer(t + 6_000_000))
        FED["frames"] += 1
    r = app.report()  # health and counts are always defined
    assert r.strokes >= 0 and set(r.modes) == {"OBSERVER_ACTIVE", "OBSERVER_HELD",
                                              "FEEDFORWARD_ONLY", "LIMP"}  # fmt: skip


def _random_frames(seed: int, n: int) -> list[can.Message]:
    """``n`` random frames (seeded): any id (mostly the DBC's), flags, length, payload."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        arb = rng.choice(IDS) if rng.random() < 0.8 else rng.randrange(0x800)
        data = bytes(rng.randrange(256) for _ in range(rng.choice((8, 8, 8, 0, 3, 7))))
        dlc = None if rng.random() < 0.9 else rng.randrange(16)
        remote, err = rng.random() < 0.02, rng.random() < 0.02
        out.append(_msg(arb, rng.random() < 0.05, data, remote, err, dlc))
    return out


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(seed=st.integers(0, 2**32 - 1), drawn=st.lists(_frame, max_size=8))
def test_random_frames_never_break_the_ecu(seed, drawn):
    """Hypothesis draws the seed of 200 random frames and a few frames of its own choosing
    (ids, lengths and flags at their edges), interleaved."""
    app = EcuApplication(CFG, CODEC)
    frames = _random_frames(seed, FRAMES_PER_EXAMPLE - len(drawn))
    for i, f in enumerate(drawn):
        frames.insert((i * 37) % (len(frames) + 1), _msg(*f))
    _feed(app, frames, _Limits())


def test_at_least_1e5_random_frames_were_fed():
    assert FED["frames"] >= min(10**5, EXAMPLES * FRAMES_PER_EXAMPLE)


@settings(max_examples=300, deadline=None)
@given(frames=st.lists(_frame, max_size=60), strokes=st.lists(st.integers(-(2**40), 2**40)))
def test_codec_supervisor_and_assembler_never_raise(frames, strokes):
    sup = FrameSupervisor({EngineTorque.NAME: 2, EngineAir.NAME: 2, TorqueRequest.NAME: 5})
    asm = StrokeAssembler()
    for i, f in enumerate(frames):
        d = CODEC.decode(_msg(*f))
        v = sup.check(d, asm.next_stroke)
        assert v is not None
        assert isinstance(sup.tick(i), FaultFlag)
    for k in strokes:
        for rec in asm.add_torque(k % STROKE_WRAP, 1.0, 1, 0) + asm.add_air(k, 2.0, None, 0):
            assert rec.k is not None
        asm.flush()


@functools.cache
def _valid_stream(n: int, start: int = 0) -> tuple[tuple[str, int, can.Message], ...]:
    """A clean plant + TCU stream of n strokes: (name, stroke, frame); built once per start
    (a mutation replaces a frame, never changes one)."""
    codec = FrameCodec()
    out = []
    for k in range(start, start + n):
        out.append(("req", k, codec.pack(TorqueRequest(k + 7, 100.0 + (k % 40)))))
        out.append(("torque", k, codec.pack(EngineTorque(k, 100.0 + (k % 40), 1))))
        out.append(("air", k, codec.pack(EngineAir(k, 260.0 + 2 * (k % 40), 1500.0))))
    return tuple(out)


_mutation = st.tuples(
    st.sampled_from(["swap", "dup", "drop", "counter", "stroke", "garbage", "wrap"]),
    st.integers(0, 10**6),
    st.integers(1, 40000),
)


@settings(max_examples=200, deadline=None)
@given(mutations=st.lists(_mutation, max_size=25), start=st.sampled_from([0, 65_500]))
def test_structured_mutations_of_a_valid_stream(mutations, start):
    stream = [m for _, _, m in _valid_stream(150, start)]
    codec = MUTATOR
    for kind, where, size in mutations:
        i = where % len(stream)
        if kind == "swap" and i + 1 < len(stream):
            stream[i], stream[i + 1] = stream[i + 1], stream[i]
        elif kind == "dup":
            stream.insert(i, stream[i])
        elif kind == "drop":
            del stream[i]
        elif kind in ("counter", "stroke", "wrap"):
            d = codec.decode(stream[i])
            if d.value is None or d.counter is None:
                continue
            sig = dict(d.signals)
            key = "StrokeIndex" if "StrokeIndex" in sig else "TargetStroke"
            counter = (d.counter + size) % 15 if kind == "counter" else d.counter
            if kind == "stroke":
                sig[key] = (int(sig[key]) + size) % STROKE_WRAP
            elif kind == "wrap":
                sig[key] = (STROKE_WRAP - 1 - size % 3 + int(sig[key]) % 3) % STROKE_WRAP
            stream[i] = codec.encode(d.name, sig, counter=counter)
        elif kind == "garbage":
            data = (size * 2654435761 % 2**64).to_bytes(8, "little")
            arb = IDS[size % len(IDS)]
            stream.insert(i, can.Message(arbitration_id=arb, is_extended_id=False, data=data))
        if not stream:
            break
    app = EcuApplication(CFG, CODEC)
    _feed(app, stream, _Limits())
