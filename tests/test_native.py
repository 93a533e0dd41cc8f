"""The native core (``ecu/control/native.pyx``) steps as :class:`TorqueController`, float for
float: the Python controller is its oracle, stepped side by side through random streams of
torques, airs, references and modes (missing and non-finite values, restarts after gaps,
every mode change and its bumpless ramp), with every output field and the whole state
compared bit for bit after each stroke. Where the module is not built (no C compiler,
``ECU_DOB_PURE=1``) the tests of the fallback choice still run.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import weakref
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu import accel
from ecu.bus.codec import DecodedFrame, FrameCodec
from ecu.bus.frames import (
    EcuStatus,
    EngineAir,
    EngineTorque,
    IgnitionCommand,
    ThrottleAirCommand,
    TorqueRequest,
)
from ecu.bus.message import BusMessage
from ecu.control import ActuatorLimits, Mode, TorqueController, stroke_controller
from ecu.control.controller import ControllerOutput
from ecu.control.spark import IgnitionPath
from ecu.lti import TransferFunction
from ecu.model import DemParameters
from hil.config import HilConfig

ROOT = Path(__file__).resolve().parents[1]

try:
    from ecu.control.native import NativeController
except ImportError:  # not built here (or pure): the fallback is what runs
    NativeController = None  # type: ignore[assignment, misc]

needs_native = pytest.mark.skipif(NativeController is None, reason="native core not built")


def _bits(x: object) -> object:
    """A field as something ``==`` compares bit for bit (NaN equal to NaN, −0 ≠ +0)."""
    return x.hex() if isinstance(x, float) else x


def _fields(out: ControllerOutput) -> tuple[object, ...]:
    return tuple(_bits(getattr(out, f)) for f in ControllerOutput.__dataclass_fields__)


def _state(c: TorqueController) -> dict[str, Any]:
    """The Python controller's state in :meth:`NativeController.state`'s terms."""
    o = c.observer
    raw: dict[str, Any] = {
        "feedforward": c.feedforward.inverse._get(),
        "inverse": o.inverse._get(),
        "q": o.q._get(),
        "model": o.model._get(),
        "applied": list(o.applied.state),
        "estimate": o.estimate,
        "equivalent_input": o.equivalent_input,
        "predicted_torque": o.predicted_torque,
        "last_command": c._last_command,
        "last_reference": c._last_reference,
        "mode": int(c._mode),
        "applied_estimate": c._applied_estimate,
        "offset": c._offset,
        "ramp_total": c._ramp_total,
        "ramp_left": c._ramp_left,
        "missing": c._missing,
        "restarts": c.restarts,
        "started": c._started,
    }
    return _hexed(raw)


def _hexed(state: dict[str, Any]) -> dict[str, Any]:
    return {
        k: [_bits(float(x)) for x in v] if isinstance(v, list) else _bits(v)
        for k, v in state.items()
    }


def _pair(*, d: int = 2, rate: float = 50.0, **kw: Any) -> tuple[TorqueController, Any]:
    """A Python controller and a native one built from a twin of it (neither started)."""

    def make() -> TorqueController:
        return TorqueController(
            DemParameters(K=0.5, d=d), TransferFunction([0.3], [1.0, -0.7]),
            ActuatorLimits(20.0, 900.0, rate), **kw,
        )  # fmt: skip

    return make(), NativeController(make())


_value = st.one_of(
    st.floats(-50.0, 400.0),
    st.integers(-50, 400),  # (a user's matrix with integer scaling decodes ints)
    st.none(),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0]),
)
_stroke = st.tuples(
    _value,  # torque, N·m
    st.one_of(st.floats(50.0, 300.0), st.integers(50, 300), st.sampled_from([math.nan, math.inf])),
    _value,  # measured air, mg
    st.sampled_from(list(Mode)),
)


@needs_native
@settings(max_examples=120, deadline=None)
@given(
    strokes=st.lists(_stroke, min_size=1, max_size=120),
    d=st.integers(1, 5),
    transport_delay=st.sampled_from([0, 1]),
    reengage=st.integers(0, 12),
    observer=st.booleans(),
    restart_after=st.integers(1, 6),
    rate=st.sampled_from([5.0, 50.0, math.inf]),
    reset=st.one_of(st.none(), st.tuples(st.floats(0.0, 300.0), st.none() | st.floats(0, 500))),
)
def test_native_steps_as_the_python_controller_bit_for_bit(
    strokes: list[tuple[Any, float, Any, Mode]],
    d: int,
    transport_delay: int,
    reengage: int,
    observer: bool,
    restart_after: int,
    rate: float,
    reset: tuple[float, float | None] | None,
) -> None:
    python, native = _pair(
        d=d, rate=rate, transport_delay=transport_delay, reengage_strokes=reengage,
        observer_enabled=observer, restart_after=restart_after,
    )  # fmt: skip
    assert _hexed(native.state()) == _state(python)  # built from it: its state
    if reset is not None:
        python.reset(*reset)
        native.reset(*reset)
    for k, (torque, reference, air, mode) in enumerate(strokes):
        a = python.step(k, torque, reference, air=air, mode=mode)
        b = native.step(k, torque, reference, air=air, mode=mode)
        assert type(b) is ControllerOutput and b.mode is a.mode
        assert _fields(b) == _fields(a), f"stroke {k}"
        assert [type(getattr(b, f)) for f in ControllerOutput.__dataclass_fields__] == [
            type(getattr(a, f)) for f in ControllerOutput.__dataclass_fields__
        ], f"stroke {k}"
        assert _hexed(native.state()) == _state(python), f"stroke {k}"
        assert native.mode is python.mode and native.last_command == python.last_command
    assert native.restarts == python.restarts


@needs_native
def test_a_long_run_with_gaps_restarts_and_mode_changes_is_the_same() -> None:
    """10⁴ strokes of the default configuration, with a ten-stroke gap (a restart of the
    observer), invalid references and a mode change every ~50 strokes: the same floats."""
    cfg = HilConfig()
    python = TorqueController.from_config(cfg)
    native = stroke_controller(cfg)
    assert isinstance(native, NativeController)
    modes = list(Mode)
    for k in range(10_000):
        torque: float | None = 100.0 + 20.0 * math.sin(k / 50.0) + 3.0 * math.sin(k * 1.7)
        if 3_000 <= k < 3_010 or k % 97 == 0:
            torque = None
        reference = math.nan if k % 211 == 0 else 110.0 + 30.0 * math.sin(k / 80.0)
        air = None if k % 13 == 0 else 200.0 + 5.0 * math.cos(k / 7.0)
        mode = modes[(k // 50) % 4] if k % 7 else Mode.OBSERVER_ACTIVE
        assert _fields(native.step(k, torque, reference, air=air, mode=mode)) == _fields(
            python.step(k, torque, reference, air=air, mode=mode)
        ), f"stroke {k}"
    assert native.restarts == python.restarts >= 1
    assert _hexed(native.state()) == _state(python)


@needs_native
def test_resets_are_the_reference_controllers() -> None:
    """A reset (the keep-alive's warm start among them) is computed by the reference
    controller and its state taken over: the same steady state, mode and ramp."""
    python, native = _pair()
    for args in [(120.0,), (80.0, 150.0), (150.0, None, Mode.FEEDFORWARD_ONLY), (0.0, 0.0)]:
        python.reset(*args)
        native.reset(*args)
        assert _hexed(native.state()) == _state(python)
        assert native.mode is python.mode


@needs_native
def test_never_started_it_starts_at_its_first_operating_point() -> None:
    """Stepped before any reset: nothing until a finite torque or reference, then steady
    there (the reference controller's reset, taken over mid-step)."""
    python, native = _pair()
    for k, torque in enumerate([None, math.nan, 90.0, 95.0]):
        reference = math.nan if k < 2 else 100.0
        a = python.step(k, torque, reference, air=None)
        assert _fields(native.step(k, torque, reference, air=None)) == _fields(a)
    assert _hexed(native.state()) == _state(python) and python._started


@needs_native
def test_what_it_cannot_run_is_refused_at_construction() -> None:
    cfg = HilConfig()
    with_spark = TorqueController.from_config(cfg, spark_enabled=True)
    with pytest.raises(ValueError, match="ignition path"):
        NativeController(with_spark)
    den = np.poly([0.5] * 17)  # a Q of order 17, DC gain 1
    deep = TorqueController(
        DemParameters(d=2), TransferFunction([float(np.sum(den))], den.tolist()),
        ActuatorLimits(0.0, 1.0, 1.0),
    )  # fmt: skip
    assert deep.observer.q._n == 17
    with pytest.raises(ValueError, match="order"):
        NativeController(deep)
    with pytest.raises(TypeError):
        NativeController(object())  # type: ignore[arg-type]


def test_the_ecu_gets_the_native_core_where_it_is_built_else_python() -> None:
    """``stroke_controller``: native for the air path where built; the ignition path of
    the torque split (and an unbuilt core) runs as Python."""
    cfg = HilConfig()
    got = stroke_controller(cfg)
    if NativeController is None:
        assert type(got) is TorqueController
    else:
        assert type(got) is NativeController and type(got.reference) is TorqueController
    spark = cfg.model_copy(update={"spark": cfg.spark.model_copy(update={"enabled": True})})
    with_spark = stroke_controller(spark)
    assert type(with_spark) is TorqueController and isinstance(with_spark.spark, IgnitionPath)


_WHICH = (
    "import json, ecu.accel as a, ecu.control as c, hil.config as h, ecu.bus.codec as b; "
    "p = b.FrameCodec()._by_name['ThrottleAirCommand'].packer; "
    "print(json.dumps([type(c.stroke_controller(h.HilConfig())).__name__, type(p).__name__]))"
)


def _which(env: dict[str, str]) -> list[str]:
    """The controller's class and the codec's packer's, in a fresh interpreter."""
    out = subprocess.run(
        [sys.executable, "-c", _WHICH], env=env, capture_output=True, text=True, check=True,
        cwd=ROOT,
    ).stdout  # fmt: skip
    names: list[str] = json.loads(out)
    return names


_PYTHON = ["TorqueController", "function"]  # the reference controller, the generated packer


def test_pure_stale_or_broken_native_core_means_the_python(tmp_path: Path) -> None:
    """``ECU_DOB_PURE=1``, a native module whose sources changed since its build, or whose
    binary does not load: the Python controller and the generated packer, nothing else."""
    env = {k: v for k, v in os.environ.items() if k not in (accel.PURE_ENV, accel.DIR_ENV)}
    assert _which({**env, accel.PURE_ENV: "1"}) == _PYTHON
    built = accel.build_dir()
    if NativeController is None or not (built / accel.MANIFEST).is_file():
        pytest.skip("native core not built")
    assert _which(env) == ["NativeController", "NativePacker"]
    copy = tmp_path / "accel" / built.name
    shutil.copytree(built, copy)
    manifest = json.loads((copy / accel.MANIFEST).read_text())
    for module in accel.NATIVE:
        manifest["sources"][module] = "0" * 64  # as if the .pyx or a reference were edited
    (copy / accel.MANIFEST).write_text(json.dumps(manifest))
    assert _which({**env, accel.DIR_ENV: str(tmp_path / "accel")}) == _PYTHON
    for module in accel.NATIVE:
        manifest["sources"][module] = accel.module_hash(module)
        accel.extension_path(copy, module).write_bytes(b"not a shared object\n" * 64)
    (copy / accel.MANIFEST).write_text(json.dumps(manifest))
    assert _which({**env, accel.DIR_ENV: str(tmp_path / "accel")}) == _PYTHON


# -- the codec's native packer and decoder (ecu/bus/native.pyx) ---------------------------

try:
    from ecu.bus.native import NativeDecoder, NativePacker
except ImportError:  # not built here (or pure): the generated Python is what runs
    NativeDecoder = NativePacker = None  # type: ignore[assignment, misc]

needs_native_codec = pytest.mark.skipif(NativePacker is None, reason="native codec not built")

_MESSAGE_SLOTS = tuple(s for s in can.Message.__slots__ if s != "__weakref__")


def _message(m: Any) -> tuple[object, ...]:
    """A frame slot by slot, with the type of each value (and of the frame)."""
    return (type(m), *((getattr(m, s), type(getattr(m, s))) for s in _MESSAGE_SLOTS))


def _outcome(call: Any, *args: Any) -> object:
    try:
        return _message(call(*args))
    except Exception as exc:  # the error the generated packer raises is the one wanted
        return (type(exc), str(exc))


_FRAME_TYPES = (EngineTorque, EngineAir, ThrottleAirCommand, IgnitionCommand, EcuStatus,
                TorqueRequest)  # fmt: skip
_number = st.one_of(
    st.floats(-2e3, 7e4),
    st.integers(-10, 70_000),
    st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 2**53, -(2**60), 2**70, True]),
    st.floats(allow_nan=False, allow_infinity=False),
)


@needs_native_codec
@settings(max_examples=300, deadline=None)
@given(
    kind=st.sampled_from(_FRAME_TYPES),
    values=st.lists(st.one_of(_number, st.none(), st.just("1")), min_size=4, max_size=4),
    strict=st.booleans(),
    repeat=st.integers(1, 20),
)
def test_native_packer_packs_as_the_generated_one(
    kind: type, values: list[Any], strict: bool, repeat: int
) -> None:
    """Random frame values — in range, to clamp, NaN, ±inf, huge or non-integral stroke
    indices, bools, None, strings — over counter wraps: the same frame slot by slot (or
    the same error), the counters in step. Two codecs side by side, one packing through
    the native packer, the other through the generated packer it holds."""
    native, generated = FrameCodec(strict=strict), FrameCodec(strict=strict)
    n = len(dataclasses.fields(kind))
    frame = kind(*values[:n])
    ours = native._by_name[kind.NAME].packer
    assert isinstance(ours, NativePacker)
    theirs = generated._by_name[kind.NAME].packer.fallback
    for _ in range(repeat):
        assert _outcome(ours, frame) == _outcome(theirs, frame)
    assert native._next_counter == generated._next_counter


@needs_native_codec
def test_native_packers_frame_is_python_cans() -> None:
    """The frame built slot by slot is the one python-can's ``__init__`` builds: equal, the
    same repr, weak-referenceable, deep-copied as a BusMessage, and its payload its own."""
    m = FrameCodec().pack(ThrottleAirCommand(7, 250.5, 0))
    ref = BusMessage(0.0, m.arbitration_id, m.is_extended_id, False, False, None, m.dlc, m.data)
    assert type(m) is BusMessage and _message(m) == _message(ref) and repr(m) == repr(ref)
    assert m.equals(ref) and weakref.ref(m)() is m
    twin = copy.deepcopy(m)
    assert _message(twin) == _message(m) and twin.data is not m.data


@needs_native_codec
@settings(max_examples=60, deadline=None)
@given(words=st.lists(st.integers(0, 2**64 - 1), min_size=1, max_size=40))
def test_native_decoder_decodes_as_the_generated_one(words: list[int]) -> None:
    """Random payloads of every message: the same signals (values and their types, in
    order), verdict, out-of-range names, typed frame (its class too) and DecodedFrame."""
    codec = FrameCodec()
    for spec in codec._by_name.values():
        ours = spec.decoder
        assert isinstance(ours, NativeDecoder)
        for w in words:
            w &= (1 << 8 * spec.length) - 1
            a = ours(w, spec.frame_id, w & 0xF, 12.5)
            b = ours.fallback(w, spec.frame_id, w & 0xF, 12.5)
            assert type(a) is type(b) and a == b
            assert [(k, type(v)) for k, v in a.signals.items()] == [
                (k, type(v)) for k, v in b.signals.items()
            ]
            assert type(a.value) is type(b.value) and a.out_of_range == b.out_of_range
            with pytest.raises(dataclasses.FrozenInstanceError):
                a.status = b.status  # type: ignore[misc]  (the real, frozen class)


@needs_native_codec
def test_plans_the_native_codec_does_not_take_stay_generated() -> None:
    """A signal wider than 52 bits (its raw values are not all doubles) or a frame longer
    than 8 bytes: refused at construction, the generated Python kept."""
    with pytest.raises(ValueError, match="52 bits"):
        NativePacker(
            "M", [("x", False)], [(0, 0, (1 << 53) - 1, 1.0, 0.0, 0.0, 1.0, 0, 1)], 1, False,
            8, False, 0, 0, 14, 1 << 16, {}, None, BusMessage, None,
        )  # fmt: skip
    with pytest.raises(ValueError, match="native packer"):
        NativePacker(
            "M", [], [], 1, False, 12, False, 0, 0, 14, 1 << 16, {}, None, BusMessage, None
        )
    plan = [("x", 0, (1 << 53) - 1, 0, 1, 0, False, 0.0, 1.0, True)]
    with pytest.raises(ValueError, match="52 bits"):
        NativeDecoder("M", plan, None, None, DecodedFrame, 0, 1, False, None)


@needs_native_codec
def test_native_packer_rounds_half_to_even_as_python() -> None:
    """Values halfway between two raw steps (Python's ``round``: to even; C's ``round``
    would go away from zero), for every float signal of every frame type."""
    native, generated = FrameCodec(), FrameCodec()
    for kind in _FRAME_TYPES:
        spec = native._by_name[kind.NAME]
        assert spec.fields is not None and spec.layout is not None
        attr = {sig: a for a, sig, _ in spec.layout.fields}
        for sig, _shift, _mask, scale, off, lo, hi, _rl, _rh in spec.fields:
            if float(scale).is_integer():
                continue
            base = {f.name: 1 for f in dataclasses.fields(kind)}
            for k in range(200):
                value = off + (k + 0.5) * scale
                if not lo <= value <= hi:
                    continue
                frame = kind(**{**base, attr[sig]: value})
                ours = native._by_name[kind.NAME].packer
                theirs = generated._by_name[kind.NAME].packer.fallback
                assert _outcome(ours, frame) == _outcome(theirs, frame), (kind.NAME, sig, k)


@needs_native_codec
@pytest.mark.parametrize(
    "scale, offset", [(0.5, 0.25), (0.3, -7.0), (2, 0.5), (0.5, 3), (2, 3), (1, -5)]
)
def test_native_decoder_conversions_of_every_kind(scale: float, offset: float) -> None:
    """The linear conversions cantools' factory does not make of our DBC — a float result
    made an int (``int()``: towards zero), int scale with a float offset and the reverse —
    as the generated decoder computes them: ``int(raw * scale + offset)`` when integral."""
    for integral in (True, False):
        plan = [("x", 4, 0xFF, 0x80, scale, offset, True, -1e9, 1e9, integral)]
        decoder = NativeDecoder("M", plan, None, None, DecodedFrame, 0, 1, False, None)
        for raw in range(256):
            signed = (raw ^ 0x80) - 0x80
            want = signed * scale + offset
            if integral:
                want = int(want)
            got = decoder(raw << 4, 1, None, 0.0).signals["x"]
            assert type(got) is type(want) and got == want, (raw, integral)


def test_an_edited_reference_makes_the_native_module_stale(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A native module is current only with its ``.pyx`` *and* the Python it computes as:
    an edit of either (here of ``controller.py`` and of ``codec.py``, in a copy of the
    tree) changes the hash its build is checked against, so the Python runs until the next
    build rather than an old binary."""
    for module, refs in accel.NATIVE.items():
        for m in (module, *refs):
            src = accel.source_path(m)
            dst = tmp_path / src.relative_to(ROOT)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
    monkeypatch.setattr(accel, "_ROOT", tmp_path)
    before = {m: accel.module_hash(m) for m in accel.NATIVE}
    assert before == {m: accel.module_hash(m) for m in accel.NATIVE}  # (deterministic)
    for ref in ("ecu/control/controller.py", "ecu/bus/codec.py"):
        with open(tmp_path / ref, "a") as f:
            f.write("# an edit\n")
    after = {m: accel.module_hash(m) for m in accel.NATIVE}
    assert all(after[m] != before[m] for m in accel.NATIVE)
    monkeypatch.setattr(accel, "_ROOT", ROOT)
    assert accel.module_hash("ecu.node.app") == accel.source_hash(accel.source_path("ecu.node.app"))


_PLAIN_DBC = """VERSION ""
NS_ :
BS_:
BU_: PLANT ECU
BO_ 272 ThrottleAirCommand: 8 ECU
 SG_ Mode : 0|3@1+ (1,0) [0|7] "" PLANT
 SG_ TargetStroke : 8|16@1+ (1,0) [0|65535] "" PLANT
 SG_ AirMassCommand : 24|16@1+ (0.05,0) [0|1E+20] "mg" PLANT
"""


@needs_native_codec
@settings(max_examples=150, deadline=None)
@given(
    air=st.one_of(st.floats(-1e3, 1e22), st.sampled_from([1e19, 3276.75, 3276.775, 1e300])),
    stroke=st.integers(-(2**20), 2**20),
    mode=st.integers(-3, 9),
)
def test_native_packer_of_a_users_matrix_without_e2e(
    tmp_path_factory: pytest.TempPathFactory, air: float, stroke: int, mode: int
) -> None:
    """A message without E2E whose physical range is wider than its raw range (values far
    beyond 16 bits pack as the raw limit, as ``round`` and the clip do in Python)."""
    path = tmp_path_factory.mktemp("dbc") / "plain.dbc"
    path.write_text(_PLAIN_DBC)
    native, generated = FrameCodec(path, e2e="auto"), FrameCodec(path, e2e="auto")
    ours = native._by_name["ThrottleAirCommand"].packer
    assert isinstance(ours, NativePacker)
    theirs = generated._by_name["ThrottleAirCommand"].packer.fallback
    frame = ThrottleAirCommand(stroke, air, mode)
    assert _outcome(ours, frame) == _outcome(theirs, frame)
