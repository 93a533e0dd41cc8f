"""What the codec knows of each message, read from the DBC once: the message plans.

Per message: its id and length, its E2E layout (found by the naming rule of
:mod:`ecu.bus.codec`), the range check of each payload signal, its SecOC layout, and —
where every payload signal is an Intel (little-endian) integer with a positive scale — its
*signal plan*: the shift, mask, sign, scale and offset of each signal. :func:`unpack` and
:func:`pack_word` run a plan on the payload as one little-endian integer and give the
values and bytes cantools' ``Message.decode`` and ``Message.encode`` give
(``tests/test_realtime.py`` cross-checks both on random frames;
``benchmarks/bench_codec.py`` measures what the plan buys over cantools). cantools handles
every other message (big-endian, float or multiplexed signals).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, NamedTuple

import e2e
from cantools.database.conversion import BaseConversion, IdentityConversion

from ecu.bus.frames import FrameLayout
from ecu.bus.secoc import (
    DATA_ID_ATTRIBUTE as SECOC_DATA_ID_ATTRIBUTE,
)
from ecu.bus.secoc import (
    FRESHNESS_LENGTH_ATTRIBUTE,
    MAC_LENGTH_ATTRIBUTE,
    SecOC,
    SecOCSettings,
    SecuredLayout,
)
from ecu.errors import ConfigError, EcuDobError

CRC_SIGNAL_SUFFIX: Final[str] = "Crc"
"""A message's E2E CRC signal is its one signal whose name ends with this."""

COUNTER_SIGNAL_SUFFIX: Final[str] = "Counter"
"""A message's E2E alive counter signal is its one signal whose name ends with this."""

DATA_ID_ATTRIBUTE: Final[str] = "E2EDataId"
"""DBC message attribute (``BA_ ... BO_``) that holds the 16-bit E2E data id."""

P01_COUNTER_MAX: Final[int] = 14
"""Largest valid E2E profile 1 alive counter; the counter wraps 14 -> 0 and 15 is invalid."""

COUNTER_INVALID: Final[int] = 15
COUNTER_MASK: Final[int] = 0x0F
DATA_ID_MODE: Final[int] = e2e.p01.E2E_P01_DATAID_BOTH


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


# -- E2E profile 1 --------------------------------------------------------------------------
# autosar-e2e's functions parse keyword arguments at a cost of ~0.5 µs a call, more than the
# CRC itself: with the header at byte 0 and the data id mode BOTH (their defaults, and every
# message of our matrix) they are called with positional arguments only (the tests check
# that both forms give the same bytes and verdicts).


def p01_checker(offset: int) -> Callable[[bytearray, int], bool]:
    """``check(data, data_id)``: the E2E P01 CRC check of a header at byte ``offset``."""
    if offset == 0:
        return e2e.p01.e2e_p01_check

    def check(data: bytearray, data_id: int) -> bool:
        return e2e.p01.e2e_p01_check(data, data_id, data_id_mode=DATA_ID_MODE, offset=offset)

    return check


def p01_protector(offset: int) -> Callable[[bytearray, int, int], None]:
    """``protect(data, data_id, counter)``: the alive counter (0..15) into its nibble and the
    E2E P01 CRC of a header at byte ``offset``, in place."""

    def protect(data: bytearray, data_id: int, counter: int) -> None:
        cb = offset + 1
        if offset == 0 and counter <= P01_COUNTER_MAX:
            # The call with the defaults increments the counter it finds (14 -> 0) before the
            # CRC: it is handed the one before.
            data[cb] = (data[cb] & 0xF0) | (counter - 1 if counter else P01_COUNTER_MAX)
            e2e.p01.e2e_p01_protect(data, data_id)
            return
        data[cb] = (data[cb] & 0xF0) | counter
        e2e.p01.e2e_p01_protect(
            data, data_id, data_id_mode=DATA_ID_MODE, offset=offset, increment_counter=False
        )

    return protect


# -- the plan of a message ------------------------------------------------------------------
class SignalPlan(NamedTuple):
    """One Intel integer signal of a plan (its fields in this order, for tuple unpacking).

    ``scale`` and ``offset`` are those of cantools' own conversion of the signal (``int``
    where cantools computes in integers), ``linear`` that the conversion is not the
    identity; ``raw_lo``/``raw_hi`` the raw values whose physical value lies inside
    [``minimum``, ``maximum``]; ``sign`` the sign bit of a signed signal (0: unsigned).
    """

    name: str
    shift: int
    mask: int
    sign: int
    scale: float
    offset: float
    linear: bool
    integral: bool
    minimum: float
    maximum: float
    raw_lo: int
    raw_hi: int


class Check(NamedTuple):
    """A payload signal's range check on receipt (``integral``: decoded as ``int``)."""

    name: str
    minimum: float
    maximum: float
    integral: bool


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """Everything the codec needs about one message, compiled from the DBC."""

    name: str
    frame_id: int
    is_extended: bool
    length: int
    message: Any  # the cantools Message: it packs and unpacks what no plan covers
    e2e: bool
    data_id: int
    counter_byte: int
    e2e_check: Callable[[bytearray, int], bool]  # (data, data_id): the CRC is right
    e2e_protect: Callable[[bytearray, int, int], None]  # (data, data_id, counter)
    e2e_names: frozenset[str]
    checks: tuple[Check, ...]
    plan: tuple[SignalPlan, ...] | None  # None: cantools packs and unpacks
    field_names: frozenset[str]
    resolution: Mapping[str, float]
    ranges: Mapping[str, tuple[float, float]]
    cycle_time_ms: int | None
    choices: Mapping[str, dict[int, str]]
    layout: FrameLayout | None = None
    secured_length: int = 0  # SecOC: the Secured I-PDU's length on the wire; 0: not secured


def _is_integral(x: float) -> bool:
    return float(x).is_integer()


def signal_range(sig: Any) -> tuple[float, float, int, int]:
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


def _signal_plan(msg_name: str, sig: Any, length_bytes: int, integral: bool) -> SignalPlan | None:
    """The plan of one cantools signal; ``None`` where cantools must pack and unpack it
    (big-endian, float, a non-positive scale, or a scale or offset cantools does not compute
    in int or float)."""
    where = f"{msg_name}.{sig.name}"
    if sig.byte_order != "little_endian" or sig.is_float or not float(sig.scale) > 0.0:
        return None
    n, start = int(sig.length), int(sig.start)
    if start < 0 or start + n > 8 * length_bytes:
        raise DbcLayoutError(f"{where}: does not fit into {length_bytes} bytes")
    minimum, maximum, rep_lo, rep_hi = signal_range(sig)
    if minimum > maximum:
        raise DbcLayoutError(f"{where}: minimum {minimum} > maximum {maximum}")
    # Raw limits whose physical values lie inside [minimum, maximum] (a tolerance of 1e-9 raw
    # steps absorbs the binary representation of decimal scales such as 0.02).
    fscale, foffset = float(sig.scale), float(sig.offset)
    raw_lo = max(rep_lo, math.ceil((minimum - foffset) / fscale - 1e-9))
    raw_hi = min(rep_hi, math.floor((maximum - foffset) / fscale + 1e-9))
    if raw_lo > raw_hi:
        raise DbcLayoutError(f"{where}: no raw value lies inside [{minimum}, {maximum}]")
    # The physical value as cantools computes it: its own conversion factory picks identity
    # (the raw integer), integer-linear or linear (raw * scale + offset) from the same scale
    # and offset, so the result is the same number of the same type.
    conv = BaseConversion.factory(scale=sig.scale, offset=sig.offset, choices=None)
    scale, offset = conv.scale, conv.offset
    if type(scale) not in (int, float) or type(offset) not in (int, float):
        return None
    if not (math.isfinite(scale) and math.isfinite(offset)):
        return None
    linear = not isinstance(conv, IdentityConversion)
    sign = (1 << (n - 1)) if sig.is_signed else 0
    return SignalPlan(
        sig.name, start, (1 << n) - 1, sign, scale, offset, linear, integral,
        minimum, maximum, raw_lo, raw_hi,
    )  # fmt: skip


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


def compile_message(msg: Any, *, e2e_required: bool) -> MessageSpec:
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
    integral = [
        not s.is_float and _is_integral(s.scale) and _is_integral(s.offset) for s in payload
    ]
    plans = [_signal_plan(name, s, length, i) for s, i in zip(payload, integral, strict=True)]
    checks: list[Check] = []
    ranges: dict[str, tuple[float, float]] = {}
    for s, i in zip(payload, integral, strict=True):
        lo, hi, _, _ = signal_range(s)
        if lo > hi:
            raise DbcLayoutError(f"{name}.{s.name}: minimum {lo} > maximum {hi}")
        checks.append(Check(s.name, lo, hi, i))
        ranges[s.name] = (lo, hi)
    choices = {s.name: {int(k): str(v) for k, v in s.choices.items()} for s in payload if s.choices}
    plan = (
        None
        if msg.is_multiplexed() or any(p is None for p in plans)
        else tuple(p for p in plans if p is not None)
    )
    cycle = msg.cycle_time
    return MessageSpec(
        name=name,
        frame_id=int(msg.frame_id),
        is_extended=bool(msg.is_extended_frame),
        length=length,
        message=msg,
        e2e=e2e_parts is not None,
        data_id=data_id,
        counter_byte=counter_byte,
        e2e_check=p01_checker(e2e_offset),
        e2e_protect=p01_protector(e2e_offset),
        e2e_names=e2e_names,
        checks=tuple(checks),
        plan=plan,
        field_names=frozenset(s.name for s in payload),
        resolution={s.name: float(s.scale) for s in payload},
        ranges=ranges,
        cycle_time_ms=int(cycle) if cycle is not None else None,
        choices=choices,
    )


# -- running a plan -------------------------------------------------------------------------
def unpack(plan: tuple[SignalPlan, ...], word: int) -> tuple[dict[str, float], tuple[str, ...]]:
    """The physical values of the payload ``word`` (little-endian), in plan order — those of
    ``Message.decode(data, decode_choices=False)``, each integral-valued signal as ``int`` —
    and the signals outside their DBC min/max (as :func:`out_of_range`)."""
    values: dict[str, float] = {}
    bad: tuple[str, ...] = ()
    for name, shift, mask, sign, scale, offset, linear, integral, lo, hi, _, _ in plan:
        raw = (word >> shift) & mask
        if sign:
            raw = (raw ^ sign) - sign
        value: float = raw  # (identity: the raw integer, as cantools gives it)
        if linear:
            value = int(raw * scale + offset) if integral else raw * scale + offset
        values[name] = value
        if not lo <= value <= hi:
            bad += (name,)
    return values, bad


def out_of_range(checks: tuple[Check, ...], values: Mapping[str, float]) -> tuple[str, ...]:
    """The signals of ``values`` outside their DBC min/max, in DBC order (the values of a
    message without a plan: cantools unpacked them)."""
    bad: tuple[str, ...] = ()
    for sig, lo, hi, _ in checks:
        if sig in values and not lo <= values[sig] <= hi:
            bad += (sig,)
    return bad


Clamp = Callable[[str, str, float, float, float], float]
"""``clamp(message, signal, value, minimum, maximum)``: the value to pack for one outside
[minimum, maximum] (or an :class:`EncodeError`)."""


def pack_word(
    name: str, plan: tuple[SignalPlan, ...], signals: Mapping[str, float], clamp: Clamp
) -> int:
    """The payload of ``signals`` (physical values by signal name) as one little-endian
    integer: what ``Message.encode(signals, strict=False)`` packs after ``clamp``.

    Raises
    ------
    KeyError
        A signal of the plan is missing from ``signals``.
    EncodeError
        A value that is not a real number, or what ``clamp`` raises.
    """
    word = 0
    try:
        for sig, shift, mask, _, scale, offset, _, _, lo, hi, raw_lo, raw_hi in plan:
            value = signals[sig]
            if not lo <= value <= hi:
                value = clamp(name, sig, value, lo, hi)
            raw = round((value - offset) / scale)
            if raw < raw_lo:
                raw = raw_lo
            elif raw > raw_hi:
                raw = raw_hi
            word |= (raw & mask) << shift
    except TypeError as exc:
        raise EncodeError(f"{name}: signal values must be real numbers ({exc})") from None
    return word


# -- SecOC ----------------------------------------------------------------------------------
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


def build_secoc(db: Any, path: Path, settings: SecOCSettings) -> SecOC:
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
