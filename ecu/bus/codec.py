"""DBC-driven CAN frame codec with AUTOSAR E2E profile 1 protection.

Everything about a frame — its id, length, signal layout, scaling, physical range, cycle time
and E2E data id — is read from the DBC (``dbc/engine.dbc`` by default). The codec finds the
E2E fields of each message by a naming rule:

* the CRC is the one signal whose name ends with :data:`CRC_SIGNAL_SUFFIX` (``"Crc"``),
* the alive counter is the one signal whose name ends with :data:`COUNTER_SIGNAL_SUFFIX`
  (``"Counter"``),
* the 16-bit E2E data id is the message attribute :data:`DATA_ID_ATTRIBUTE` (``"E2EDataId"``).

The layout must be the one ``e2e.p01`` of the autosar-e2e package implements: the CRC is a
whole byte at byte offset ``o`` and the counter is the low nibble of byte ``o + 1`` (the
package's ``offset`` argument is that byte offset ``o``). The data id is included in the CRC
in mode ``E2E_P01_DATAID_BOTH`` (low byte, then high byte; E2E variant 1A). As in the AUTOSAR
profile 1 specification (and the package), the alive counter runs 0..14 and wraps to 0; the
value 15 is invalid and the package's check rejects it.

cantools unpacks every received frame (any byte order, multiplexing, float signals: the frames
of a combustion analyser or a production ECU use them); the codec adds the E2E check, the
range check and the typed value of :mod:`ecu.bus.frames`. On the sending side a compiled
packer (the DBC's signals as shift/mask/scale tuples, one little-endian integer per frame) is
about twice as fast as cantools' ``encode`` and covers every Intel integer signal; cantools
packs the rest. The tests cross-check both against cantools; ``benchmarks/bench_codec.py``
measures them.

Optionally (``secoc=``, :meth:`FrameCodec.for_bus` with ``bus.secoc.enabled``) messages are
authenticated in the style of AUTOSAR SecOC (:mod:`ecu.bus.secoc`): the packer appends the
truncated freshness value and MAC to the E2E-protected frame (a 12-byte CAN FD frame), and
the decoder checks length, E2E, then the MAC and freshness (:attr:`DecodeStatus.AUTH_FAILED`).
The secured messages are looked up only where an unknown id would be, so the path of an
unsecured frame is the same code with or without SecOC.

Receiving never raises: :meth:`FrameCodec.decode` turns every defect into a
:class:`DecodeStatus`. Sending may raise :class:`EncodeError`: a bad value on the sending side
of a node is a programming error.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

import can
import cantools
import e2e
from cantools.database.conversion import BaseConversion, IdentityConversion

from ecu.bus.frames import (
    DEFAULT_DBC_PATH,
    FRAME_TYPES,
    LAYOUTS,
    STROKE_WRAP,
    Frame,
    FrameLayout,
    layout,
)
from ecu.bus.message import BusMessage
from ecu.bus.secoc import (
    DATA_ID_ATTRIBUTE as SECOC_DATA_ID_ATTRIBUTE,
)
from ecu.bus.secoc import (
    FRESHNESS_LENGTH_ATTRIBUTE,
    MAC_LENGTH_ATTRIBUTE,
    SecOC,
    SecOCSettings,
    SecuredLayout,
    load_keys,
)
from ecu.errors import ConfigError, EcuDobError
from ecu.frozen import fast_frozen_init, slot_twin

if TYPE_CHECKING:
    from ecu.config import BusConfig

__all__ = [
    "COUNTER_SIGNAL_SUFFIX",
    "CRC_SIGNAL_SUFFIX",
    "DATA_ID_ATTRIBUTE",
    "DEFAULT_DBC_PATH",
    "P01_COUNTER_MAX",
    "CodecError",
    "DbcLayoutError",
    "DecodeStatus",
    "DecodedFrame",
    "EncodeError",
    "FrameCodec",
    "UnknownNameError",
]

"""The repository's CAN matrix, found relative to this file."""

CRC_SIGNAL_SUFFIX: Final[str] = "Crc"
"""A message's E2E CRC signal is its one signal whose name ends with this."""

COUNTER_SIGNAL_SUFFIX: Final[str] = "Counter"
"""A message's E2E alive counter signal is its one signal whose name ends with this."""

DATA_ID_ATTRIBUTE: Final[str] = "E2EDataId"
"""DBC message attribute (``BA_ ... BO_``) that holds the 16-bit E2E data id."""

P01_COUNTER_MAX: Final[int] = 14
"""Largest valid E2E profile 1 alive counter; the counter wraps 14 -> 0 and 15 is invalid."""

_P01_COUNTER_INVALID: Final[int] = 15
_COUNTER_MASK: Final[int] = 0x0F
_DATA_ID_MODE: Final[int] = e2e.p01.E2E_P01_DATAID_BOTH
_p01_protect = e2e.p01.e2e_p01_protect
_p01_check = e2e.p01.e2e_p01_check
# The C functions parse keyword arguments at a cost of ~0.25 µs a call, as much as the CRC
# itself: where the header is at byte 0 and the data id mode is BOTH (their defaults, and
# every message of our matrix), the hot path calls them with positional arguments only
# (tests/test_hotpath.py checks both forms give the same bytes and verdicts).


def _p01_checker(offset: int) -> Callable[[bytearray, int], bool]:
    """``check(data, data_id)``: the E2E P01 CRC check of a header at byte ``offset``."""
    if offset == 0:
        return _p01_check

    def check(data: bytearray, data_id: int) -> bool:
        return _p01_check(data, data_id, data_id_mode=_DATA_ID_MODE, offset=offset)

    return check


class CodecError(EcuDobError):
    """Root of the errors the codec raises (never on the receive path)."""


class DbcLayoutError(CodecError):
    """The DBC does not meet the codec's rules (E2E layout, data id, signal encoding)."""


class UnknownNameError(CodecError, LookupError):
    """A message or signal name that is not in the DBC."""


class EncodeError(CodecError, ValueError):
    """Signals that cannot be encoded.

    Raised for a missing or unknown signal, a non-finite value, a counter outside 0..15, and —
    only when the codec is ``strict`` — a value outside the DBC min/max of its signal.
    """


class DecodeStatus(enum.Enum):
    """Outcome of :meth:`FrameCodec.decode`, in the order the checks are made."""

    OK = "ok"
    """CRC valid and every signal within its DBC min/max."""
    INVALID_FRAME = "invalid_frame"
    """Not a data frame (remote or error frame) or not a readable message object."""
    UNKNOWN_ID = "unknown_id"
    """Arbitration id (with its standard/extended flag) not in the DBC."""
    BAD_LENGTH = "bad_length"
    """DLC or payload length differs from the DBC message length."""
    INVALID_COUNTER = "invalid_counter"
    """Alive counter 15, which E2E profile 1 never sends."""
    CRC_ERROR = "crc_error"
    """E2E profile 1 CRC mismatch."""
    AUTH_FAILED = "auth_failed"
    """SecOC (a secured message, :mod:`ecu.bus.secoc`): the truncated MAC does not verify
    for any freshness value the receiver accepts — a forged, replayed, old or tampered
    frame, or one without its authenticator (the plain 8-byte frame)."""
    OUT_OF_RANGE = "out_of_range"
    """CRC valid but at least one signal outside its DBC min/max (named in ``out_of_range``)."""


@fast_frozen_init
@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """A received frame, decoded.

    Attributes
    ----------
    name : str
        DBC message name; ``""`` when the id is unknown.
    arbitration_id : int
        CAN identifier as received.
    status : DecodeStatus
        Result of the checks.
    signals : Mapping[str, float]
        Physical values of the payload signals (CRC and counter excluded), in the DBC units.
        Signals with integer scale and offset are ``int``. Filled when ``status`` is ``OK`` or
        ``OUT_OF_RANGE`` (out-of-range values are reported unclamped), empty otherwise.
    counter : int or None
        The E2E alive counter (0..14); ``None`` unless ``status`` is ``OK`` or ``OUT_OF_RANGE``.
    timestamp : float
        ``msg.timestamp`` [s].
    out_of_range : tuple of str
        Names of the signals outside their DBC min/max.
    value : Frame or None
        The typed frame (:mod:`ecu.bus.frames`) when the message is bound to a frame type
        and ``status`` is ``OK`` or ``OUT_OF_RANGE``.
    protected : bool
        The message carries E2E profile 1 (CRC and alive counter). An unprotected frame of
        someone else's CAN matrix has no counter to check: its receiver falls back to
        timeouts and range checks.
    """

    name: str
    arbitration_id: int
    status: DecodeStatus
    signals: Mapping[str, float]
    counter: int | None
    timestamp: float
    out_of_range: tuple[str, ...] = ()
    value: Frame | None = None
    protected: bool = True

    @property
    def ok(self) -> bool:
        """``True`` when ``status`` is :attr:`DecodeStatus.OK`."""
        return self.status is DecodeStatus.OK


# A payload signal of the compiled encoder:
# (name, shift [bit], mask, scale, offset, minimum, maximum, raw_lo, raw_hi)
_Field = tuple[str, int, int, float, float, float, float, int, int]
# A payload signal's range check on receipt: (name, minimum, maximum, integer-valued)
_Check = tuple[str, float, float, bool]

# A payload signal of the compiled decoder: (name, shift [bit], mask, sign bit (0: unsigned),
# scale, offset, cantools applies the linear conversion, minimum, maximum, integer-valued)
_DecodeField = tuple[str, int, int, int, float, float, bool, float, float, bool]
# The generated decoder of one message: (payload as little-endian int, arbitration id,
# counter, timestamp) -> the DecodedFrame; the generated packer: typed frame -> can.Message.
_Decoder = Callable[[int, int, int | None, float], DecodedFrame]
_Packer = Callable[[Any], can.Message]

_EMPTY: Final[Mapping[str, float]] = {}


@dataclass(frozen=True, slots=True)
class _MessageSpec:
    """Everything the hot path needs about one message, compiled from the DBC."""

    name: str
    frame_id: int
    is_extended: bool
    length: int
    message: Any  # the cantools Message: it unpacks every frame (any byte order, mux, float)
    e2e: bool
    data_id: int
    e2e_offset: int
    counter_byte: int
    e2e_check: Callable[[bytearray, int], bool]  # (data, data_id): the CRC is right
    e2e_names: frozenset[str]
    checks: tuple[_Check, ...]
    fields: tuple[_Field, ...] | None  # None: cantools packs (big-endian, float, multiplexed)
    field_names: frozenset[str]
    resolution: Mapping[str, float]
    ranges: Mapping[str, tuple[float, float]]
    cycle_time_ms: int | None
    choices: Mapping[str, dict[int, str]]
    layout: FrameLayout | None
    decode_plan: tuple[_DecodeField, ...] | None = None  # None: cantools unpacks
    decoder: _Decoder | None = None  # generated from decode_plan when the codec is built
    packer: _Packer | None = None  # generated from fields and the layout (typed frames)
    # (both in C where ecu/bus/native.pyx is built: _native_decoder, _native_packer)
    secured_length: int = 0  # SecOC: the Secured I-PDU's length on the wire; 0: not secured


def _is_integral(x: float) -> bool:
    return float(x).is_integer()


def _signal_range(sig: Any) -> tuple[float, float, int, int]:
    """(minimum, maximum) physical and the raw representation limits of a signal."""
    n = int(sig.length)
    if sig.is_float:
        big = float("inf")
        return (
            float(sig.minimum) if sig.minimum is not None else -big,
            float(sig.maximum) if sig.maximum is not None else big,
            0,
            0,
        )
    if sig.is_signed:
        rep_lo, rep_hi = -(1 << (n - 1)), (1 << (n - 1)) - 1
    else:
        rep_lo, rep_hi = 0, (1 << n) - 1
    scale, offset = float(sig.scale), float(sig.offset)
    ends = sorted((rep_lo * scale + offset, rep_hi * scale + offset))
    minimum = float(sig.minimum) if sig.minimum is not None else ends[0]
    maximum = float(sig.maximum) if sig.maximum is not None else ends[1]
    return minimum, maximum, rep_lo, rep_hi


def _compile_signal(msg_name: str, sig: Any, length_bytes: int) -> _Field | None:
    """Compile one cantools signal for the fast encoder; ``None`` where cantools must pack
    it (big-endian, float or non-positive scale)."""
    where = f"{msg_name}.{sig.name}"
    if sig.byte_order != "little_endian" or sig.is_float or not float(sig.scale) > 0.0:
        return None
    if sig.start < 0 or sig.start + sig.length > 8 * length_bytes:
        raise DbcLayoutError(f"{where}: does not fit into {length_bytes} bytes")
    scale, offset = float(sig.scale), float(sig.offset)
    minimum, maximum, rep_lo, rep_hi = _signal_range(sig)
    if minimum > maximum:
        raise DbcLayoutError(f"{where}: minimum {minimum} > maximum {maximum}")
    # Raw limits whose physical values lie inside [minimum, maximum] (a tolerance of 1e-9 raw
    # steps absorbs the binary representation of decimal scales such as 0.02).
    raw_lo = max(rep_lo, math.ceil((minimum - offset) / scale - 1e-9))
    raw_hi = min(rep_hi, math.floor((maximum - offset) / scale + 1e-9))
    if raw_lo > raw_hi:
        raise DbcLayoutError(f"{where}: no raw value lies inside [{minimum}, {maximum}]")
    n = int(sig.length)
    return (sig.name, int(sig.start), (1 << n) - 1, scale, offset, minimum, maximum, raw_lo, raw_hi)


def _e2e_layout(msg: Any, *, required: bool) -> tuple[Any, Any, int] | None:
    """The CRC signal, counter signal and data id of a message, or ``None`` without E2E.

    ``required``: every message must be protected (the project's own DBC). Otherwise a
    message is protected when it has all three parts and unprotected when it has none.
    """
    name: str = msg.name
    crc_sigs = [s for s in msg.signals if s.name.endswith(CRC_SIGNAL_SUFFIX)]
    ctr_sigs = [s for s in msg.signals if s.name.endswith(COUNTER_SIGNAL_SUFFIX)]
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    has_id = DATA_ID_ATTRIBUTE in attrs
    if not required and not (len(crc_sigs) == 1 and len(ctr_sigs) == 1 and has_id):
        return None
    if len(crc_sigs) != 1 or len(ctr_sigs) != 1:
        raise DbcLayoutError(
            f"{name}: needs exactly one signal named *{CRC_SIGNAL_SUFFIX} and one named "
            f"*{COUNTER_SIGNAL_SUFFIX}, found {len(crc_sigs)} and {len(ctr_sigs)}"
        )
    if not has_id:
        raise DbcLayoutError(f"{name}: message attribute {DATA_ID_ATTRIBUTE} is not set")
    data_id = int(attrs[DATA_ID_ATTRIBUTE].value)
    if not 0 <= data_id <= 0xFFFF:
        raise DbcLayoutError(f"{name}: {DATA_ID_ATTRIBUTE} {data_id} is not a 16-bit value")
    return crc_sigs[0], ctr_sigs[0], data_id


def _compile_message(msg: Any, *, e2e_required: bool) -> _MessageSpec:
    """Compile one cantools message; raise :class:`DbcLayoutError` if it breaks the rules."""
    name: str = msg.name
    if msg.is_container:
        raise DbcLayoutError(f"{name}: container messages are not supported")
    length = int(msg.length)
    e2e_parts = _e2e_layout(msg, required=e2e_required)
    e2e_offset = counter_byte = data_id = 0
    e2e_names: frozenset[str] = frozenset()
    if e2e_parts is not None:
        crc, ctr, data_id = e2e_parts
        # autosar-e2e P01: CRC byte at byte `offset`, counter = low nibble of byte `offset + 1`.
        if crc.byte_order != "little_endian" or crc.length != 8 or crc.start % 8 != 0:
            raise DbcLayoutError(f"{name}.{crc.name}: the E2E CRC must be one whole byte")
        e2e_offset = crc.start // 8
        if (
            ctr.byte_order != "little_endian"
            or ctr.length != 4
            or ctr.start != 8 * (e2e_offset + 1)
            or e2e_offset + 2 > length
        ):
            raise DbcLayoutError(
                f"{name}.{ctr.name}: the E2E counter must be the low nibble of the byte after "
                "the CRC"
            )
        counter_byte = e2e_offset + 1
        e2e_names = frozenset((crc.name, ctr.name))
    payload = [s for s in msg.signals if s.name not in e2e_names]
    compiled = [_compile_signal(name, s, length) for s in payload]
    fields = (
        None
        if msg.is_multiplexed() or any(f is None for f in compiled)
        else tuple(f for f in compiled if f is not None)
    )
    checks: list[_Check] = []
    ranges: dict[str, tuple[float, float]] = {}
    for s in payload:
        lo, hi, _, _ = _signal_range(s)
        if lo > hi:
            raise DbcLayoutError(f"{name}.{s.name}: minimum {lo} > maximum {hi}")
        integral = not s.is_float and _is_integral(s.scale) and _is_integral(s.offset)
        checks.append((s.name, lo, hi, integral))
        ranges[s.name] = (lo, hi)
    choices = {s.name: {int(k): str(v) for k, v in s.choices.items()} for s in payload if s.choices}
    plan = [_decode_field(s, length, check[3]) for s, check in zip(payload, checks, strict=True)]
    decode_plan = (
        None
        if msg.is_multiplexed() or any(f is None for f in plan)
        else tuple(f for f in plan if f is not None)
    )
    cycle = msg.cycle_time
    return _MessageSpec(
        name=name,
        frame_id=int(msg.frame_id),
        is_extended=bool(msg.is_extended_frame),
        length=length,
        message=msg,
        e2e=e2e_parts is not None,
        data_id=data_id,
        e2e_offset=e2e_offset,
        counter_byte=counter_byte,
        e2e_check=_p01_checker(e2e_offset),
        e2e_names=e2e_names,
        checks=tuple(checks),
        fields=fields,
        field_names=frozenset(s.name for s in payload),
        resolution={s.name: float(s.scale) for s in payload},
        ranges=ranges,
        cycle_time_ms=int(cycle) if cycle is not None else None,
        choices=choices,
        layout=None,
        decode_plan=decode_plan,
    )


def _build_lines(cls: type, values: Mapping[str, str], env: dict[str, Any]) -> list[str]:
    """Source lines that leave in ``o`` the instance of the frozen, slotted dataclass ``cls``
    with each field set to the expression ``values[field]``, without the generated
    ``__init__`` (which sets each field through ``object.__setattr__``): the fields stored
    into its :func:`~ecu.frozen.slot_twin`, which then becomes a ``cls``, or where the
    layouts differ, through the slot descriptors. The names the lines use go into ``env``.
    The instance is the one ``cls(...)`` would make (no ``__post_init__``, no field unset).
    """
    names = [f.name for f in dataclasses.fields(cls)]
    assert "__post_init__" not in cls.__dict__ and set(values) == set(names)
    tag = cls.__name__
    env["_new"], env[f"_C_{tag}"] = object.__new__, cls
    twin = slot_twin(cls)
    if twin is not None:
        env[f"_W_{tag}"] = twin
        return [
            f"    o = _new(_W_{tag})",
            *(f"    o.{n} = {values[n]}" for n in names),
            f"    o.__class__ = _C_{tag}",
        ]
    env.update({f"_S_{tag}_{n}": getattr(cls, n).__set__ for n in names})
    return [f"    o = _new(_C_{tag})", *(f"    _S_{tag}_{n}(o, {values[n]})" for n in names)]


def _make_decoder(spec: _MessageSpec) -> _Decoder | None:
    """The decoder of one message, generated from its plan (one pass from the payload
    integer to the typed frame, constants bound at start-up); ``None`` without a plan."""
    plan = spec.decode_plan
    if plan is None:
        return None
    env: dict[str, Any] = {
        "_OK": DecodeStatus.OK,
        "_OOR": DecodeStatus.OUT_OF_RANGE,
        "_NAME": spec.name,
        "_E2E": spec.e2e,
    }
    lines = ["def decode(word, arb, ctr, ts):"]
    var = {}
    for i, (sig, shift, mask, sign, scale, offset, linear, lo, hi, integral) in enumerate(plan):
        v = var[sig] = f"v{i}"
        env[f"_LO{i}"], env[f"_HI{i}"], env[f"_SC{i}"], env[f"_OF{i}"] = lo, hi, scale, offset
        raw = f"((word >> {shift}) & {mask})"
        if sign:
            raw = f"(({raw} ^ {sign}) - {sign})"
        expr = f"{raw} * _SC{i} + _OF{i}" if linear else raw
        if integral and linear:
            expr = f"int({expr})"
        lines.append(f"    {v} = {expr}")
    items = ", ".join(f"{sig!r}: {var[sig]}" for sig, *_ in plan)
    lines.append(f"    signals = {{{items}}}")
    lay = spec.layout
    if lay is not None:
        lines += _build_lines(lay.cls, {attr: var[sig] for attr, sig, _ in lay.fields}, env)
        lines.append("    value = o")
    else:
        lines.append("    value = None")
    tests = [f"_LO{i} <= {var[sig]} <= _HI{i}" for i, (sig, *_) in enumerate(plan)]
    in_range = " and ".join(tests)
    lines += [
        f"    if {in_range or 'True'}:",
        "        status = _OK",
        "        out_of_range = ()",
        "    else:",
        "        status = _OOR",
        "        out_of_range = tuple(n for n, ok in ("
        + "".join(f"({sig!r}, {t}), " for (sig, *_), t in zip(plan, tests, strict=True))
        + ") if not ok)",
    ]
    frame = {
        "name": "_NAME",
        "arbitration_id": "arb",
        "status": "status",
        "signals": "signals",
        "counter": "ctr",
        "timestamp": "ts",
        "out_of_range": "out_of_range",
        "value": "value",
        "protected": "_E2E",
    }
    lines += _build_lines(DecodedFrame, frame, env)
    lines.append("    return o")
    exec("\n".join(lines), env)  # our own source, built from the DBC
    fn: _Decoder = env["decode"]
    return _native_decoder(spec, plan, fn)


def _native_decoder(spec: _MessageSpec, plan: tuple[_DecodeField, ...], fn: _Decoder) -> _Decoder:
    """``fn``, the generated decoder, in C (``ecu/bus/native.pyx``: the same frames), where
    that module is built and takes the plan; else ``fn``."""
    if spec.length > 8:
        return fn
    try:
        from ecu.bus.native import NativeDecoder
    except ImportError:  # not built here: the generated decoder as Python
        return fn
    lay = spec.layout
    index = {sig: i for i, (sig, *_) in enumerate(plan)}
    layout = [(attr, index[sig]) for attr, sig, _ in lay.fields] if lay is not None else None
    try:
        decoder: _Decoder = NativeDecoder(
            spec.name, plan, layout, lay.cls if lay is not None else None, DecodedFrame,
            DecodeStatus.OK, DecodeStatus.OUT_OF_RANGE, spec.e2e, fn,
        )  # fmt: skip
    except Exception:  # a plan it does not take (a signal wider than 52 bits, …)
        return fn
    return decoder


def _make_packer(
    spec: _MessageSpec,
    clamp: Callable[..., float],
    counters: dict[str, int],
    secure: Callable[[bytearray], can.Message] | None = None,
) -> _Packer | None:
    """The packer of a typed frame with the rolling counter of ``counters`` (the compiled
    fields, the E2E protection and the ``can.Message``, constants bound at start-up);
    ``None`` when cantools packs the message or no frame type is bound. ``secure`` (a
    SecOC-secured message) turns the E2E-protected Authentic I-PDU into the message sent."""
    lay, fields = spec.layout, spec.fields
    if lay is None or fields is None:
        return None
    env: dict[str, Any] = {
        "_clamp": clamp,
        "_NAME": spec.name,
        "_Err": EncodeError,
        "_NEXT": counters,
        "_protect": _p01_protect,
        "_MODE": _DATA_ID_MODE,
        "_Message": BusMessage,
        "_secure": secure,
    }
    attr_of = {sig: (attr, wrap) for attr, sig, wrap in lay.fields}
    lines = ["def pack(frame):"]
    # As FrameLayout.to_signals: every attribute read (stroke indices reduced mod 2^16) ...
    for j, (attr, _sig, wrap) in enumerate(lay.fields):
        lines.append(f"    a{j} = frame.{attr}" + (f" % {STROKE_WRAP}" if wrap else ""))
    index = {sig: j for j, (_a, sig, _w) in enumerate(lay.fields)}
    # ... then the fields in DBC order, as _pack_compiled.
    lines += ["    word = 0", "    try:"]
    for i, (sig, shift, mask, scale, off, lo, hi, raw_lo, raw_hi) in enumerate(fields):
        assert sig in attr_of
        env.update({f"_LO{i}": lo, f"_HI{i}": hi, f"_SC{i}": scale, f"_OF{i}": off})
        env.update({f"_RL{i}": raw_lo, f"_RH{i}": raw_hi, f"_SIG{i}": sig})
        lines += [
            f"        value = a{index[sig]}",
            f"        if not _LO{i} <= value <= _HI{i}:",
            f"            value = _clamp(_NAME, _SIG{i}, value, _LO{i}, _HI{i})",
            f"        raw = round((value - _OF{i}) / _SC{i})",
            f"        if raw < _RL{i}:",
            f"            raw = _RL{i}",
            f"        elif raw > _RH{i}:",
            f"            raw = _RH{i}",
            f"        word |= (raw & {mask}) << {shift}",
        ]
    lines += [
        "    except TypeError as exc:",
        '        raise _Err(f"{_NAME}: signal values must be real numbers ({exc})") from None',
        f"    data = bytearray(word.to_bytes({spec.length}, 'little'))",
    ]
    if spec.e2e:  # as FrameCodec._encode: the counter advances once the frame exists
        cb = spec.counter_byte
        lines.append("    ctr = _NEXT[_NAME]")
        if spec.e2e_offset == 0:
            # The call without keywords (see _p01_checker) increments the counter it
            # finds, 14 -> 0, before the CRC: it is handed the one before ``ctr``.
            lines += [
                f"    data[{cb}] = (data[{cb}] & 0xF0) | (ctr - 1 if ctr else {P01_COUNTER_MAX})",
                f"    _protect(data, {spec.data_id})",
            ]
        else:
            lines += [
                f"    data[{cb}] = (data[{cb}] & 0xF0) | ctr",
                f"    _protect(data, {spec.data_id}, data_id_mode=_MODE, "
                f"offset={spec.e2e_offset}, increment_counter=False)",
            ]
        lines.append(f"    _NEXT[_NAME] = 0 if ctr >= {P01_COUNTER_MAX} else ctr + 1")
    if secure is not None:
        lines.append("    return _secure(data)")
    else:
        # Positional: (timestamp, arbitration_id, is_extended_id, is_remote_frame,
        # is_error_frame, channel, dlc, data), 0.17 µs less than by keyword.
        lines.append(
            f"    return _Message(0.0, {spec.frame_id}, {spec.is_extended}, False, False, None, "
            f"{spec.length}, data)"
        )
    exec("\n".join(lines), env)  # our own source, built from the DBC
    fn: _Packer = env["pack"]
    return _native_packer(spec, counters, fn)


def _native_packer(spec: _MessageSpec, counters: dict[str, int], fn: _Packer) -> _Packer:
    """``fn``, the generated packer, in C (``ecu/bus/native.pyx``: the same frames, the
    arithmetic on C doubles, ``fn`` for the values it does not take), where that module is
    built and takes the plan (not a SecOC-secured message, nor an E2E header but at byte
    0); else ``fn``."""
    lay, fields = spec.layout, spec.fields
    assert lay is not None and fields is not None
    if spec.secured_length or (spec.e2e and spec.e2e_offset != 0):
        return fn
    try:
        from ecu.bus.native import NativePacker
    except ImportError:  # not built here: the generated packer as Python
        return fn
    index = {sig: j for j, (_a, sig, _w) in enumerate(lay.fields)}
    try:
        packer: _Packer = NativePacker(
            spec.name,
            [(attr, wrap) for attr, _sig, wrap in lay.fields],
            [(index[f[0]], *f[1:]) for f in fields],
            spec.frame_id, spec.is_extended, spec.length, spec.e2e, spec.counter_byte,
            spec.data_id, P01_COUNTER_MAX, STROKE_WRAP, counters, _p01_protect, BusMessage, fn,
        )  # fmt: skip
    except Exception:  # a plan it does not take (a signal wider than 52 bits, …)
        return fn
    return packer


def _secoc_layout(msg: Any, definitions: Mapping[str, Any]) -> SecuredLayout | None:
    """The secured layout of a message from its DBC attributes (``SecOCDataId`` set, the
    lengths given or their defaults), ``None`` without ``SecOCDataId``."""
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    if SECOC_DATA_ID_ATTRIBUTE not in attrs:
        return None

    def value(name: str, fallback: int) -> int:
        if name in attrs:
            return int(attrs[name].value)
        d = definitions.get(name)
        return int(d.default_value) if d is not None and d.default_value is not None else fallback

    try:
        return SecuredLayout(
            name=msg.name,
            data_id=int(attrs[SECOC_DATA_ID_ATTRIBUTE].value),
            authentic_length=int(msg.length),
            freshness_bits=value(FRESHNESS_LENGTH_ATTRIBUTE, 8),
            mac_bits=value(MAC_LENGTH_ATTRIBUTE, 24),
        )
    except (TypeError, ValueError) as exc:
        raise DbcLayoutError(str(exc)) from None


def _build_secoc(db: Any, path: Path, settings: SecOCSettings) -> SecOC:
    """The SecOC of a codec: the layouts of the messages ``settings`` secures, keyed."""
    definitions = db.dbc.attribute_definitions if db.dbc is not None else {}
    layouts: dict[str, SecuredLayout] = {}
    for msg in db.messages:
        lay = _secoc_layout(msg, definitions)
        if lay is not None:
            layouts[msg.name] = lay
    if settings.messages:
        names = [m.name for m in db.messages]
        for name in settings.messages:
            if name not in names:
                raise ConfigError(
                    f"bus.secoc.messages: no message {name!r} in {path} (it has {', '.join(names)})"
                )
            if name not in layouts:
                raise ConfigError(
                    f"bus.secoc.messages: {name} has no {SECOC_DATA_ID_ATTRIBUTE} attribute "
                    f"in {path}: its secured layout is not defined"
                )
        layouts = {n: layouts[n] for n in layouts if n in settings.messages}
    if not layouts:
        raise ConfigError(f"bus.secoc: no message of {path} has a {SECOC_DATA_ID_ATTRIBUTE}")
    ids = [lay.data_id for lay in layouts.values()]
    if len(set(ids)) != len(ids):
        raise DbcLayoutError(f"{path}: {SECOC_DATA_ID_ATTRIBUTE}s are not distinct: {sorted(ids)}")
    return SecOC(layouts, settings.keys, window=settings.window, state=settings.freshness)


def _secured_sender(spec: _MessageSpec, secoc: SecOC) -> Callable[[bytearray], can.Message]:
    """Authentic I-PDU (E2E-protected) → the CAN FD frame of the Secured I-PDU."""
    sign = secoc.secure
    name, fid, ext, length = spec.name, spec.frame_id, spec.is_extended, spec.secured_length

    def send(data: bytearray) -> can.Message:
        return BusMessage(
            arbitration_id=fid, is_extended_id=ext, is_fd=True, dlc=length, data=sign(name, data)
        )

    return send


def _decode_field(sig: Any, length_bytes: int, integral: bool) -> _DecodeField | None:
    """Compile one cantools signal for the fast decoder; ``None`` where cantools must unpack
    it (big-endian, float, or a scale or offset that is not a finite int or float).

    The physical value is computed as cantools computes it: its own conversion factory picks
    identity (the raw integer), integer-linear or linear (``raw * scale + offset``) from the
    same scale and offset, so the result is the same number of the same type.
    """
    if sig.byte_order != "little_endian" or sig.is_float:
        return None
    n, start = int(sig.length), int(sig.start)
    if start < 0 or start + n > 8 * length_bytes or n < 1:
        return None
    conv = BaseConversion.factory(scale=sig.scale, offset=sig.offset, choices=None)
    scale, offset = conv.scale, conv.offset
    numbers = (int, float)
    if type(scale) not in numbers or type(offset) not in numbers:
        return None
    if not (math.isfinite(scale) and math.isfinite(offset)):
        return None
    linear = not isinstance(conv, IdentityConversion)
    lo, hi, _, _ = _signal_range(sig)
    sign = (1 << (n - 1)) if sig.is_signed else 0
    return (sig.name, start, (1 << n) - 1, sign, scale, offset, linear, lo, hi, integral)


class FrameCodec:
    """Encode and decode the frames of a DBC, with E2E profile 1 protection.

    Parameters
    ----------
    dbc_path : str or Path, optional
        DBC file; default :data:`DEFAULT_DBC_PATH` (the repository's ``dbc/engine.dbc``).
    strict : bool, default False
        Encoding policy for values outside the DBC min/max of their signal: ``False`` clamps
        them to the nearest value inside [min, max] (and inside the raw range of the signal);
        ``True`` raises :class:`EncodeError`. Decoding is the same in both modes.
    e2e : {"required", "auto"}
        ``required`` (the project's DBC): every message must carry E2E profile 1.
        ``auto`` (someone else's CAN matrix): a message with a ``*Crc`` and a ``*Counter``
        signal and the ``E2EDataId`` attribute is protected, any other message is not.
    frames : tuple of frame types
        The typed vocabulary (:mod:`ecu.bus.frames`) bound to the DBC: a message of one of
        these names must have exactly the type's payload signals.
    compiled : bool
        Generate, at start-up, a decoder for every non-multiplexed message whose payload
        signals are Intel integers, and a packer for every typed frame the compiled fields
        cover: one pass from the payload to the typed frame and back, the same values as
        cantools (``tests/test_codec.py`` cross-checks both). ``False``: cantools unpacks
        every frame and typed frames go through the signal mapping (the reference path).
    secoc : SecOCSettings, optional
        Authenticated frames (:mod:`ecu.bus.secoc`, AUTOSAR SecOC profile 1 style): the
        secured messages are sent as CAN FD frames Authentic I-PDU ‖ FV ‖ MAC, and a
        received one whose MAC does not verify is :attr:`DecodeStatus.AUTH_FAILED`. The
        codec then keeps this node's freshness counters (:attr:`secoc`): one codec per node.
        :meth:`for_bus` builds it from ``bus.secoc``.

    Raises
    ------
    DbcLayoutError
        A DBC that cantools cannot read, a message whose E2E parts are missing or where
        ``e2e.p01`` does not expect them, or a frame type whose signals the DBC lacks.

    Notes
    -----
    cantools unpacks every received frame, whatever its byte order, multiplexing or signal
    type; the codec adds the E2E check, the range check and the typed value. Sending uses a
    compiled packer (one little-endian integer per frame) for the messages it covers and
    cantools for the rest (big-endian, float, multiplexed); ``benchmarks/bench_codec.py``
    measures both. The codec keeps one rolling alive counter per message for
    :meth:`encode`; it is not thread-safe. :meth:`decode` is stateless (sequence checks
    belong to the receiver) except for SecOC's freshness: a secured frame accepted once is
    refused as a replay the second time.

    Examples
    --------
    >>> from ecu.bus import FrameCodec
    >>> from ecu.bus.frames import EngineTorque
    >>> codec = FrameCodec()  # dbc/engine.dbc
    >>> msg = codec.pack(EngineTorque(stroke=7, torque_nm=123.456, cylinder=3))
    >>> hex(msg.arbitration_id), msg.dlc, codec.resolution("EngineTorque", "IndicatedTorque")
    ('0x100', 8, 0.01)
    >>> frame = codec.decode(msg)
    >>> frame.status.name, frame.counter, frame.value.stroke, round(frame.value.torque_nm, 2)
    ('OK', 0, 7, 123.46)
    >>> msg.data[3] ^= 0xFF  # one corrupted byte
    >>> codec.decode(msg).status.name
    'CRC_ERROR'
    """

    def __init__(
        self,
        dbc_path: str | Path | None = None,
        *,
        strict: bool = False,
        e2e: Literal["required", "auto"] = "required",
        frames: tuple[type[Frame], ...] = FRAME_TYPES,
        compiled: bool = True,
        secoc: SecOCSettings | None = None,
    ) -> None:
        path = Path(dbc_path) if dbc_path is not None else DEFAULT_DBC_PATH
        self._path = path
        self._strict = strict
        try:
            db = cantools.database.load_file(str(path), database_format="dbc")
        except OSError as exc:
            raise DbcLayoutError(f"cannot read DBC {str(path)!r}: {exc.strerror}") from None
        except Exception as exc:  # cantools raises many kinds on a malformed file
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise DbcLayoutError(f"DBC {str(path)!r} does not parse: {first}") from None
        if not isinstance(db, cantools.database.can.Database):
            raise DbcLayoutError(f"{path}: not a CAN database")
        self._db = db
        specs = [_compile_message(m, e2e_required=e2e == "required") for m in db.messages]
        self._by_name: dict[str, _MessageSpec] = {s.name: s for s in specs}
        for cls in frames:
            spec = self._by_name.get(cls.NAME)
            if spec is None:
                continue
            lay = LAYOUTS.get(cls.NAME) or layout(cls)
            if lay.signals != spec.field_names:
                raise DbcLayoutError(
                    f"{cls.NAME}: the DBC's payload signals {sorted(spec.field_names)} are not "
                    f"those of the frame type ({sorted(lay.signals)})"
                )
            self._by_name[cls.NAME] = dataclasses.replace(spec, layout=lay)
        ids = [s.data_id for s in self._by_name.values() if s.e2e]
        if len(set(ids)) != len(ids):
            raise DbcLayoutError(f"{path}: E2E data ids are not distinct: {sorted(ids)}")
        self._secoc: SecOC | None = None
        self._senders: dict[str, Callable[[bytearray], can.Message]] = {}
        if secoc is not None:
            self._secoc = _build_secoc(db, path, secoc)
            for name, sec in self._secoc.layouts.items():
                spec = dataclasses.replace(self._by_name[name], secured_length=sec.secured_length)
                self._by_name[name] = spec
                self._senders[name] = _secured_sender(spec, self._secoc)
        self._next_counter: dict[str, int] = dict.fromkeys(self._by_name, 0)
        if compiled:
            for name, spec in self._by_name.items():
                self._by_name[name] = dataclasses.replace(
                    spec,
                    decoder=_make_decoder(spec),
                    packer=_make_packer(
                        spec, self._clamp, self._next_counter, self._senders.get(name)
                    ),
                )
        # Secured messages are looked up only where an unknown id would be: the unsecured
        # receive path is the same code as without SecOC.
        self._by_id: dict[int, _MessageSpec] = {}
        self._secured_by_id: dict[int, _MessageSpec] = {}
        for s in self._by_name.values():
            key = s.frame_id | (0x8000_0000 if s.is_extended else 0)
            (self._secured_by_id if s.secured_length else self._by_id)[key] = s

    @classmethod
    def for_bus(
        cls, bus: BusConfig, dbc_path: str | Path | None = None, *, after: object = None
    ) -> FrameCodec:
        """The codec of a node on the configured bus: the plain one, or with
        ``bus.secoc.enabled`` the one that signs and verifies the secured messages with the
        keys of ``bus.secoc.keys`` (each node has its own freshness counters).

        ``after``: the codec of the node this one restarts (a warm restart): its freshness
        counters are carried over, as an AUTOSAR ECU keeps them in non-volatile memory, so
        the restarted node neither reuses its values nor is refused by its receivers.

        Raises
        ------
        ConfigError
            SecOC on a classic CAN bus (secured frames are CAN FD), no key file, a key file
            that cannot be read or is malformed, a secured message it has no key for, or a
            ``bus.secoc.messages`` entry the DBC does not secure.
        """
        sc = bus.secoc
        if not sc.enabled:
            return cls(dbc_path)
        if not bus.fd:
            raise ConfigError(
                "bus.secoc.enabled: secured frames are CAN FD frames; set bus.fd = true (--fd)"
            )
        if sc.keys is None:
            raise ConfigError("bus.secoc.enabled needs bus.secoc.keys, the key file")
        state = None
        if isinstance(after, FrameCodec) and after.secoc is not None:
            state = after.secoc.freshness.state()
        settings = SecOCSettings(load_keys(sc.keys), tuple(sc.messages), sc.window, state)
        return cls(dbc_path, secoc=settings)

    # ------------------------------------------------------------------ lookups
    @property
    def secoc(self) -> SecOC | None:
        """The node's SecOC (keys, layouts, freshness), ``None`` without SecOC."""
        return self._secoc

    def secured(self, name: str) -> bool:
        """Whether message ``name`` is sent and received as a SecOC Secured I-PDU."""
        return self._spec(name).secured_length > 0

    @property
    def dbc_path(self) -> Path:
        """Path of the loaded DBC file."""
        return self._path

    @property
    def strict(self) -> bool:
        """Whether :meth:`encode` raises (``True``) or clamps (``False``) out-of-range values."""
        return self._strict

    @property
    def database(self) -> cantools.database.can.Database:
        """The underlying ``cantools.database.can.Database``."""
        return self._db

    def _spec(self, name: str) -> _MessageSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise UnknownNameError(f"unknown message {name!r}") from None

    def message_names(self) -> tuple[str, ...]:
        """Names of all messages in the DBC, in DBC order."""
        return tuple(self._by_name)

    def frame_id(self, name: str | type[Frame]) -> int:
        """CAN arbitration id of a message (by name or frame type)."""
        return self._spec(name if isinstance(name, str) else name.NAME).frame_id

    def data_id(self, name: str) -> int:
        """16-bit E2E profile 1 data id of message ``name`` (DBC attribute ``E2EDataId``)."""
        return self._spec(name).data_id

    def protected(self, name: str) -> bool:
        """Whether message ``name`` carries E2E profile 1 (CRC and alive counter)."""
        return self._spec(name).e2e

    def cycle_time_ms(self, name: str) -> int | None:
        """``GenMsgCycleTime`` of message ``name`` [ms], ``None`` if not set."""
        return self._spec(name).cycle_time_ms

    def signal_names(self, name: str) -> tuple[str, ...]:
        """Payload signal names of message ``name`` (CRC and counter excluded)."""
        return tuple(c[0] for c in self._spec(name).checks)

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        """DBC (minimum, maximum) of a payload signal, in its physical unit."""
        try:
            return self._spec(name).ranges[signal]
        except KeyError:
            raise UnknownNameError(f"message {name!r} has no payload signal {signal!r}") from None

    def resolution(self, name: str, signal: str) -> float:
        """Scale (physical value of one raw step) of a payload signal, in its physical unit."""
        try:
            return self._spec(name).resolution[signal]
        except KeyError:
            raise UnknownNameError(f"message {name!r} has no payload signal {signal!r}") from None

    def value_table(self, name: str, signal: str) -> dict[int, str]:
        """Value table (``VAL_``) of a payload signal; empty if it has none."""
        spec = self._spec(name)
        if signal not in spec.field_names:
            raise UnknownNameError(f"message {name!r} has no payload signal {signal!r}")
        return dict(spec.choices.get(signal, {}))

    def continue_counter(self, name: str, last: int) -> None:
        """Make the rolling alive counter of ``name`` go on after ``last`` (0..14), as a
        sender taking over a stream (e.g. a plant model after a replayed log) must."""
        self._spec(name)
        if not 0 <= last <= P01_COUNTER_MAX:
            raise EncodeError(f"{name}: alive counter {last} outside 0..{P01_COUNTER_MAX}")
        self._next_counter[name] = 0 if last >= P01_COUNTER_MAX else last + 1

    # ------------------------------------------------------------------ encode
    def pack(self, frame: Frame, *, counter: int | None = None) -> can.Message:
        """Encode a typed frame (see :meth:`encode`)."""
        spec = self._by_name.get(frame.NAME)
        packer = spec.packer if spec is not None else None
        if spec is None or packer is None or counter is not None:
            spec = self._spec(frame.NAME)
            lay = spec.layout
            if lay is None:
                raise UnknownNameError(f"{frame.NAME} is not bound to a frame type in {self._path}")
            return self._encode(spec, lay.to_signals(frame), counter)
        # The generated packer: the same frame as the general path, in one pass.
        return packer(frame)

    def encode(
        self, name: str, signals: Mapping[str, float], *, counter: int | None = None
    ) -> can.Message:
        """Encode and E2E-protect one frame.

        Parameters
        ----------
        name : str
            DBC message name.
        signals : Mapping[str, float]
            Physical value of every payload signal, in its DBC unit (CRC and counter excluded).
        counter : int, optional
            Alive counter to send, 0..15 (15 is the P01 invalid value, for fault injection).
            ``None`` uses the rolling counter of this message, 0, 1, ..., 14, 0, ...; an
            explicit counter does not advance the rolling one.

        Returns
        -------
        can.Message
            Data frame of the DBC length; for a protected message with the CRC computed by
            ``e2e.p01.e2e_p01_protect`` over the message's data id (mode BOTH).

        Raises
        ------
        UnknownNameError
            If ``name`` is not a message of the DBC.
        EncodeError
            If a payload signal is missing or unknown, a value is not finite (NaN is never
            clamped), the counter is outside 0..15, or — when ``strict`` — a value lies outside
            its DBC min/max. Non-strict codecs clamp such values instead.
        """
        return self._encode(self._spec(name), signals, counter)

    def _encode(
        self, spec: _MessageSpec, signals: Mapping[str, float], counter: int | None
    ) -> can.Message:
        name = spec.name
        if counter is None:
            ctr = self._next_counter[name]
        elif 0 <= counter <= _COUNTER_MASK:
            ctr = int(counter)
        else:
            raise EncodeError(f"{name}: alive counter {counter} outside 0..15")
        if spec.fields is None and spec.message.is_multiplexed():
            self._check_names(spec, signals, subset=True)
        elif len(signals) != len(spec.field_names):
            self._check_names(spec, signals)
        if spec.fields is not None:
            data = self._pack_compiled(spec, signals)
        else:
            data = self._pack_cantools(spec, signals)
        if spec.e2e:
            cb = spec.counter_byte
            data[cb] = (data[cb] & 0xF0) | ctr
            _p01_protect(
                data,
                spec.data_id,
                data_id_mode=_DATA_ID_MODE,
                offset=spec.e2e_offset,
                increment_counter=False,
            )
            if counter is None:  # advance only once the frame exists
                self._next_counter[name] = 0 if ctr >= P01_COUNTER_MAX else ctr + 1
        if spec.secured_length:  # SecOC: Authentic I-PDU ‖ FV ‖ MAC, a CAN FD frame
            return self._senders[name](data)
        return BusMessage(
            arbitration_id=spec.frame_id,
            is_extended_id=spec.is_extended,
            dlc=spec.length,
            data=data,
        )

    def _clamp(self, name: str, sig: str, value: float, lo: float, hi: float) -> float:
        if not lo <= value <= hi:
            if value != value:
                raise EncodeError(f"{name}.{sig}: value is NaN")
            if self._strict:
                raise EncodeError(f"{name}.{sig}: {value} outside [{lo}, {hi}]")
            value = lo if value < lo else hi
        return value

    def _pack_compiled(self, spec: _MessageSpec, signals: Mapping[str, float]) -> bytearray:
        assert spec.fields is not None
        name = spec.name
        word = 0
        try:
            for sig, shift, mask, scale, off, lo, hi, raw_lo, raw_hi in spec.fields:
                value = signals[sig]
                if not lo <= value <= hi:
                    value = self._clamp(name, sig, value, lo, hi)
                raw = round((value - off) / scale)
                if raw < raw_lo:
                    raw = raw_lo
                elif raw > raw_hi:
                    raw = raw_hi
                word |= (raw & mask) << shift
        except KeyError:
            self._check_names(spec, signals)
            raise
        except TypeError as exc:
            raise EncodeError(f"{name}: signal values must be real numbers ({exc})") from None
        return bytearray(word.to_bytes(spec.length, "little"))

    def _pack_cantools(self, spec: _MessageSpec, signals: Mapping[str, float]) -> bytearray:
        name = spec.name
        values: dict[str, float] = {}
        for sig, lo, hi, _integral in spec.checks:
            if sig not in signals:
                continue
            try:
                values[sig] = self._clamp(name, sig, signals[sig], lo, hi)
            except TypeError as exc:
                raise EncodeError(f"{name}: signal values must be real numbers ({exc})") from None
        for sig in spec.e2e_names:
            values[sig] = 0
        try:
            data = spec.message.encode(values, strict=False)
        except Exception as exc:  # cantools: missing multiplexer, unencodable value …
            raise EncodeError(f"{name}: {exc}") from None
        return bytearray(data)

    @staticmethod
    def _check_names(
        spec: _MessageSpec, signals: Mapping[str, float], *, subset: bool = False
    ) -> None:
        given = set(signals)
        missing = [] if subset else sorted(spec.field_names - given)
        unknown = sorted(given - spec.field_names)
        if missing or unknown:
            raise EncodeError(f"{spec.name}: missing signals {missing}, unknown signals {unknown}")

    # ------------------------------------------------------------------ decode
    def decode_inputs(self, msg: can.Message) -> tuple[DecodedFrame, ...]:
        """The frames one received message carries: itself, on the project's own matrix
        (see :class:`ecu.bus.matrix.MappedCodec` for a user's). Never raises."""
        return (self.decode(msg),)

    def decode(self, msg: can.Message) -> DecodedFrame:
        """Check and decode one received frame. Never raises.

        Parameters
        ----------
        msg : can.Message
            Received frame.

        Returns
        -------
        DecodedFrame
            ``status`` tells what is wrong, checked in the order of :class:`DecodeStatus`;
            signals, counter and the typed value are filled only for ``OK`` and
            ``OUT_OF_RANGE``.
        """
        try:
            return self._decode(msg)
        except Exception:  # the receive path must not raise, whatever object it is handed
            return DecodedFrame(
                "", _safe_int(getattr(msg, "arbitration_id", -1)), DecodeStatus.INVALID_FRAME,
                _EMPTY, None, _safe_float(getattr(msg, "timestamp", 0.0)),
            )  # fmt: skip

    def inspect(self, msg: can.Message) -> DecodedFrame:
        """Check and decode like :meth:`decode`, the MAC of a secured frame included, but
        leave the receiver's freshness as it was, so that the frame's own :meth:`decode`
        still accepts it: for a decision taken before a frame is processed (the keep-alive's
        first crank event). Never raises."""
        secoc = self._secoc
        if secoc is None:
            return self.decode(msg)
        before = secoc.freshness.state()
        try:
            return self.decode(msg)
        finally:
            secoc.freshness.restore(before)

    def _decode(self, msg: can.Message) -> DecodedFrame:
        arb = msg.arbitration_id
        ts = msg.timestamp
        if msg.is_remote_frame or msg.is_error_frame:
            return DecodedFrame("", arb, DecodeStatus.INVALID_FRAME, _EMPTY, None, ts)
        spec = self._by_id.get(arb | 0x8000_0000 if msg.is_extended_id else arb)
        if spec is None:
            secured = self._secured_by_id.get(arb | 0x8000_0000 if msg.is_extended_id else arb)
            if secured is not None:
                return self._decode_secured(secured, msg)
            return DecodedFrame("", arb, DecodeStatus.UNKNOWN_ID, _EMPTY, None, ts)
        data = msg.data
        n = spec.length
        if len(data) != n or msg.dlc != n:
            return DecodedFrame(
                spec.name, arb, DecodeStatus.BAD_LENGTH, _EMPTY, None, ts, (), None, spec.e2e
            )
        ctr: int | None = None
        if spec.e2e:
            if type(data) is not bytearray:
                data = bytearray(data)  # e2e_p01_check wants a writable buffer
            ctr = data[spec.counter_byte] & _COUNTER_MASK
            if ctr == _P01_COUNTER_INVALID:
                return DecodedFrame(spec.name, arb, DecodeStatus.INVALID_COUNTER, _EMPTY, None, ts)
            if not spec.e2e_check(data, spec.data_id):
                return DecodedFrame(spec.name, arb, DecodeStatus.CRC_ERROR, _EMPTY, None, ts)
        decoder = spec.decoder
        if decoder is not None:  # Intel integer signals: one pass, as cantools computes them
            return decoder(int.from_bytes(data, "little"), arb, ctr, ts)
        return self._decode_cantools(spec, arb, ctr, ts, data)

    def _decode_secured(self, spec: _MessageSpec, msg: can.Message) -> DecodedFrame:
        """A frame of a SecOC-secured message: its length, the E2E check of its Authentic
        I-PDU (corruption is a CRC error, as without SecOC), then the MAC and freshness."""
        arb = msg.arbitration_id
        ts = msg.timestamp
        data = msg.data
        n = spec.length
        e2e = spec.e2e
        if len(data) != spec.secured_length or msg.dlc != spec.secured_length:
            # The plain frame, without its authenticator, is what a sender without the key
            # sends: an authentication failure, not a wiring fault.
            status = DecodeStatus.AUTH_FAILED if len(data) == n else DecodeStatus.BAD_LENGTH
            return DecodedFrame(spec.name, arb, status, _EMPTY, None, ts, (), None, e2e)
        authentic = data[:n]
        if type(authentic) is not bytearray:
            authentic = bytearray(authentic)  # e2e_p01_check wants a writable buffer
        ctr: int | None = None
        if e2e:
            ctr = authentic[spec.counter_byte] & _COUNTER_MASK
            if ctr == _P01_COUNTER_INVALID:
                return DecodedFrame(spec.name, arb, DecodeStatus.INVALID_COUNTER, _EMPTY, None, ts)
            if not spec.e2e_check(authentic, spec.data_id):
                return DecodedFrame(spec.name, arb, DecodeStatus.CRC_ERROR, _EMPTY, None, ts)
        secoc = self._secoc
        if secoc is None or not secoc.verify(spec.name, data):
            return DecodedFrame(
                spec.name, arb, DecodeStatus.AUTH_FAILED, _EMPTY, None, ts, (), None, e2e
            )
        decoder = spec.decoder
        if decoder is not None:
            return decoder(int.from_bytes(authentic, "little"), arb, ctr, ts)
        return self._decode_cantools(spec, arb, ctr, ts, authentic)

    def _decode_cantools(
        self, spec: _MessageSpec, arb: int, ctr: int | None, ts: float, data: Any
    ) -> DecodedFrame:
        """cantools unpacks (big-endian, float, multiplexed signals), the codec checks."""
        try:
            raw_values = spec.message.decode(bytes(data), decode_choices=False)
        except Exception:  # a multiplexer value the DBC does not define, …
            return DecodedFrame(spec.name, arb, DecodeStatus.INVALID_FRAME, _EMPTY, None, ts)
        values: dict[str, float] = {}
        bad: list[str] | None = None
        for sig, lo, hi, integral in spec.checks:
            if sig not in raw_values:
                continue  # a multiplexed signal of another page
            value: float = raw_values[sig]
            if integral:
                value = int(value)
            values[sig] = value
            if not lo <= value <= hi:
                if bad is None:
                    bad = []
                bad.append(sig)
        typed = spec.layout.from_signals(values) if spec.layout is not None else None
        e2e = spec.e2e
        if bad is None:
            return DecodedFrame(spec.name, arb, DecodeStatus.OK, values, ctr, ts, (), typed, e2e)
        return DecodedFrame(
            spec.name, arb, DecodeStatus.OUT_OF_RANGE, values, ctr, ts, tuple(bad), typed, e2e
        )


def _safe_int(x: object) -> int:
    return x if isinstance(x, int) else -1


def _safe_float(x: object) -> float:
    return float(x) if isinstance(x, int | float) else 0.0
