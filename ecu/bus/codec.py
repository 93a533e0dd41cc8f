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

What the codec knows of each message is read from the DBC once (:mod:`ecu.bus.plans`). A
message whose payload signals are all Intel integers is packed and unpacked by its signal
plan (one little-endian integer per frame, the values cantools gives); cantools packs and
unpacks every other one (any byte order, multiplexing, float signals: the frames of a
combustion analyser or a production ECU use them). The codec adds the E2E check, the range
check and the typed value of :mod:`ecu.bus.frames`. The tests cross-check the plans
against cantools; ``benchmarks/bench_codec.py`` measures both.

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
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Final, Literal

import can
import cantools

from ecu.bus.decoded import DecodedFrame, DecodeStatus
from ecu.bus.frames import (
    DEFAULT_DBC_PATH,
    FRAME_TYPES,
    LAYOUTS,
    Frame,
    layout,
)
from ecu.bus.message import BusMessage
from ecu.bus.plans import (
    COUNTER_INVALID,
    COUNTER_MASK,
    COUNTER_SIGNAL_SUFFIX,
    CRC_SIGNAL_SUFFIX,
    DATA_ID_ATTRIBUTE,
    P01_COUNTER_MAX,
    CodecError,
    DbcLayoutError,
    EncodeError,
    MessageSpec,
    UnknownNameError,
    build_secoc,
    compile_message,
    out_of_range,
    pack_word,
    unpack,
)
from ecu.bus.secoc import SecOC, SecOCSettings, load_keys
from ecu.errors import ConfigError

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

_EMPTY: Final[Mapping[str, float]] = {}


def _secured_sender(spec: MessageSpec, secoc: SecOC) -> Callable[[bytearray], can.Message]:
    """Authentic I-PDU (E2E-protected) → the CAN FD frame of the Secured I-PDU."""
    sign = secoc.secure
    name, fid, ext, length = spec.name, spec.frame_id, spec.is_extended, spec.secured_length

    def send(data: bytearray) -> can.Message:
        return BusMessage(
            arbitration_id=fid, is_extended_id=ext, is_fd=True, dlc=length, data=sign(name, data)
        )

    return send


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
        Pack and unpack every non-multiplexed message whose payload signals are Intel
        integers by its signal plan (:mod:`ecu.bus.plans`): the same values and bytes as
        cantools (``tests/test_realtime.py`` cross-checks both). ``False``: cantools packs
        and unpacks every frame (the reference path).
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
    A message of Intel integer signals is packed and unpacked by its plan, any other
    (big-endian, float, multiplexed) by cantools; the codec adds the E2E check, the range
    check and the typed value; ``benchmarks/bench_codec.py`` measures both. The codec keeps
    one rolling alive counter per message for :meth:`encode`; it is not thread-safe.
    :meth:`decode` is stateless (sequence checks belong to the receiver) except for SecOC's
    freshness: a secured frame accepted once is refused as a replay the second time.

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
        specs = [compile_message(m, e2e_required=e2e == "required") for m in db.messages]
        if not compiled:
            specs = [dataclasses.replace(spec, plan=None) for spec in specs]
        self._by_name: dict[str, MessageSpec] = {s.name: s for s in specs}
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
            self._secoc = build_secoc(db, path, secoc)
            for name, sec in self._secoc.layouts.items():
                spec = dataclasses.replace(self._by_name[name], secured_length=sec.secured_length)
                self._by_name[name] = spec
                self._senders[name] = _secured_sender(spec, self._secoc)
        self._next_counter: dict[str, int] = dict.fromkeys(self._by_name, 0)
        # Secured messages are looked up only where an unknown id would be: the unsecured
        # receive path is the same code as without SecOC.
        self._by_id: dict[int, MessageSpec] = {}
        self._secured_by_id: dict[int, MessageSpec] = {}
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

    def _spec(self, name: str) -> MessageSpec:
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
        spec = self._spec(frame.NAME)
        lay = spec.layout
        if lay is None:
            raise UnknownNameError(f"{frame.NAME} is not bound to a frame type in {self._path}")
        return self._encode(spec, lay.to_signals(frame), counter)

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
        self, spec: MessageSpec, signals: Mapping[str, float], counter: int | None
    ) -> can.Message:
        name = spec.name
        if counter is None:
            ctr = self._next_counter[name]
        elif 0 <= counter <= COUNTER_MASK:
            ctr = int(counter)
        else:
            raise EncodeError(f"{name}: alive counter {counter} outside 0..15")
        if spec.plan is None and spec.message.is_multiplexed():
            self._check_names(spec, signals, subset=True)
        elif len(signals) != len(spec.field_names):
            self._check_names(spec, signals)
        if spec.plan is not None:
            try:
                word = pack_word(name, spec.plan, signals, self._clamp)
            except KeyError:
                self._check_names(spec, signals)
                raise
            data = bytearray(word.to_bytes(spec.length, "little"))
        else:
            data = self._pack_cantools(spec, signals)
        if spec.e2e:
            spec.e2e_protect(data, spec.data_id, ctr)
            if counter is None:  # advance only once the frame exists
                self._next_counter[name] = 0 if ctr >= P01_COUNTER_MAX else ctr + 1
        if spec.secured_length:  # SecOC: Authentic I-PDU ‖ FV ‖ MAC, a CAN FD frame
            return self._senders[name](data)
        # Positional: (timestamp, arbitration_id, is_extended_id, is_remote_frame,
        # is_error_frame, channel, dlc, data), as python-can's keywords would set them.
        return BusMessage(
            0.0, spec.frame_id, spec.is_extended, False, False, None, spec.length, data
        )

    def _clamp(self, name: str, sig: str, value: float, lo: float, hi: float) -> float:
        if not lo <= value <= hi:
            if value != value:
                raise EncodeError(f"{name}.{sig}: value is NaN")
            if self._strict:
                raise EncodeError(f"{name}.{sig}: {value} outside [{lo}, {hi}]")
            value = lo if value < lo else hi
        return value

    def _pack_cantools(self, spec: MessageSpec, signals: Mapping[str, float]) -> bytearray:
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
        spec: MessageSpec, signals: Mapping[str, float], *, subset: bool = False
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
            arb = msg.arbitration_id
            ts = msg.timestamp
            if msg.is_remote_frame or msg.is_error_frame:
                return DecodedFrame("", arb, DecodeStatus.INVALID_FRAME, _EMPTY, None, ts)
            key = arb | 0x8000_0000 if msg.is_extended_id else arb
            spec = self._by_id.get(key)
            if spec is None:
                secured = self._secured_by_id.get(key)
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
                ctr = data[spec.counter_byte] & COUNTER_MASK
                if ctr == COUNTER_INVALID:
                    status = DecodeStatus.INVALID_COUNTER
                    return DecodedFrame(spec.name, arb, status, _EMPTY, None, ts)
                if not spec.e2e_check(data, spec.data_id):
                    return DecodedFrame(spec.name, arb, DecodeStatus.CRC_ERROR, _EMPTY, None, ts)
            return self._payload(spec, arb, ctr, ts, data)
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

    def _decode_secured(self, spec: MessageSpec, msg: can.Message) -> DecodedFrame:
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
            ctr = authentic[spec.counter_byte] & COUNTER_MASK
            if ctr == COUNTER_INVALID:
                return DecodedFrame(spec.name, arb, DecodeStatus.INVALID_COUNTER, _EMPTY, None, ts)
            if not spec.e2e_check(authentic, spec.data_id):
                return DecodedFrame(spec.name, arb, DecodeStatus.CRC_ERROR, _EMPTY, None, ts)
        secoc = self._secoc
        if secoc is None or not secoc.verify(spec.name, data):
            return DecodedFrame(
                spec.name, arb, DecodeStatus.AUTH_FAILED, _EMPTY, None, ts, (), None, e2e
            )
        return self._payload(spec, arb, ctr, ts, authentic)

    def _payload(
        self, spec: MessageSpec, arb: int, ctr: int | None, ts: float, data: bytearray
    ) -> DecodedFrame:
        """A frame whose length and E2E are right: its signals (by the plan, or cantools
        for big-endian, float and multiplexed signals), their ranges, the typed value."""
        if spec.plan is not None:
            values, bad = unpack(spec.plan, int.from_bytes(data, "little"))
        else:
            try:
                raw = spec.message.decode(bytes(data), decode_choices=False)
            except Exception:  # a multiplexer value the DBC does not define, …
                return DecodedFrame(spec.name, arb, DecodeStatus.INVALID_FRAME, _EMPTY, None, ts)
            values = {
                sig: int(raw[sig]) if integral else raw[sig]
                for sig, _, _, integral in spec.checks
                if sig in raw  # (not a multiplexed signal of another page)
            }
            bad = out_of_range(spec.checks, values)
        typed = spec.layout.from_signals(values) if spec.layout is not None else None
        status = DecodeStatus.OUT_OF_RANGE if bad else DecodeStatus.OK
        return DecodedFrame(spec.name, arb, status, values, ctr, ts, bad, typed, spec.e2e)


def _safe_int(x: object) -> int:
    return x if isinstance(x, int) else -1


def _safe_float(x: object) -> float:
    return float(x) if isinstance(x, int | float) else 0.0
