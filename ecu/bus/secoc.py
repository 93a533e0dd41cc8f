"""Authenticated frames in the style of AUTOSAR SecOC (profile 1: 24-bit CMAC, 8-bit FV).

A *Secured I-PDU* is the *Authentic I-PDU* (the 8-byte frame of ``dbc/engine.dbc`` as it
is, E2E CRC and alive counter included), followed by the truncated freshness value and the
truncated authenticator::

    | Authentic I-PDU (8 bytes) | FV (8 LSBs of the 64-bit FV) | MAC (24 MSBs of the CMAC) |

The authenticator is AES-128-CMAC (RFC 4493, NIST SP 800-38B) over
``Data ID (16 bit, big-endian) ‖ Authentic I-PDU ‖ full freshness value (64 bit,
big-endian)``; the Data ID is the message's ``SecOCDataId`` attribute in the DBC, the
freshness and MAC lengths its ``SecOCFreshnessTxLength`` and ``SecOCMacTxLength`` (bits).
8 + 1 + 3 = 12 bytes: a CAN FD frame.

Freshness (:class:`FreshnessManager`): the sender keeps one monotonic counter per message
(the first frame carries 1). The receiver keeps the last freshness value it accepted per
message and rebuilds the full value from its high part and the transmitted low bits, as
AUTOSAR's SecOC does (``SWS_SecOC_00094``): with ``L`` the last accepted value and ``r``
the received ``n`` bits, the candidate is ``L`` with its ``n`` low bits replaced by ``r``,
plus ``2^n`` when that is not greater than ``L``. It is accepted only when the MAC over it
verifies and it lies within ``window`` values after ``L``; a window wider than ``2^n``
gives further candidates ``+2^n, +2·2^n, …`` (one CMAC each, a bounded number of
verification attempts), so a receiver resynchronises after up to ``window − 1`` lost
frames. A repeated (replayed) or older frame never verifies: its freshness value is not
greater than ``L``.

This module is pure: no bus, no clock, no file access except :func:`load_keys`. The codec
(:class:`ecu.bus.codec.FrameCodec`) reads the layouts from the DBC and calls
:meth:`SecOC.secure` and :meth:`SecOC.verify`.
"""

from __future__ import annotations

import difflib
import hmac
import os
import stat
import tomllib
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from ecu.errors import ConfigError
from ecu.extras import require
from ecu.report import Report

if TYPE_CHECKING:
    from cryptography.hazmat.primitives.cmac import CMAC

__all__ = [
    "DATA_ID_ATTRIBUTE",
    "FRESHNESS_LENGTH_ATTRIBUTE",
    "FULL_FRESHNESS_BITS",
    "KEY_BYTES",
    "MAC_LENGTH_ATTRIBUTE",
    "FreshnessManager",
    "FreshnessState",
    "SecOC",
    "SecOCKeyWarning",
    "SecOCKeys",
    "SecOCSettings",
    "SecuredLayout",
    "aes_cmac",
    "load_keys",
]

DATA_ID_ATTRIBUTE: Final[str] = "SecOCDataId"
"""DBC message attribute: the 16-bit SecOC Data ID (``SecOCDataId``) of a secured message."""

FRESHNESS_LENGTH_ATTRIBUTE: Final[str] = "SecOCFreshnessTxLength"
"""DBC message attribute: bits of the freshness value sent in the frame (profile 1: 8)."""

MAC_LENGTH_ATTRIBUTE: Final[str] = "SecOCMacTxLength"
"""DBC message attribute: bits of the truncated MAC sent in the frame (profile 1: 24)."""

FULL_FRESHNESS_BITS: Final[int] = 64
"""Width of the full freshness value that enters the MAC."""

KEY_BYTES: Final[int] = 16
"""AES-128: a key is 16 bytes (32 hex digits)."""

CAN_FD_LENGTHS: Final[frozenset[int]] = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
"""The payload lengths a CAN FD frame can have, bytes."""

_FV_MAX: Final[int] = (1 << FULL_FRESHNESS_BITS) - 1

_warned: set[str] = set()  # key files warned about in this process (once each)


def _keyed_cmac(key: bytes) -> CMAC:
    """A CMAC context keyed with ``key`` (``cryptography``, the ``secoc`` extra, is imported
    when SecOC is used)."""
    cmac = require("cryptography.hazmat.primitives.cmac", "secoc", "authenticated frames")
    ciphers = require("cryptography.hazmat.primitives.ciphers", "secoc", "authenticated frames")
    context: CMAC = cmac.CMAC(ciphers.algorithms.AES(key))
    return context


def aes_cmac(key: bytes, message: bytes) -> bytes:
    """AES-CMAC of ``message`` (RFC 4493): the full 16-byte tag.

    Parameters
    ----------
    key : bytes
        AES key, 16 bytes (AES-128; 24 or 32 select AES-192/256).
    message : bytes
        Any length, also empty.
    """
    c = _keyed_cmac(key)
    c.update(message)
    return c.finalize()


class SecOCKeyWarning(UserWarning):
    """The key file can be read by other users than its owner."""


@dataclass(frozen=True, slots=True)
class SecuredLayout:
    """The secured layout of one message, from its DBC attributes.

    Attributes
    ----------
    name : str
        DBC message name.
    data_id : int
        16-bit SecOC Data ID (``SecOCDataId``), distinct per message.
    authentic_length : int
        Length of the Authentic I-PDU (the DBC message length), bytes.
    freshness_bits : int
        Bits of the freshness value sent (its least significant ones), a multiple of 8.
    mac_bits : int
        Bits of the MAC sent (its most significant ones), a multiple of 8, at most 128.
    """

    name: str
    data_id: int
    authentic_length: int
    freshness_bits: int = 8
    mac_bits: int = 24

    def __post_init__(self) -> None:
        where = f"{self.name}: secured layout"
        if not 0 <= self.data_id <= 0xFFFF:
            raise ValueError(f"{where}: {DATA_ID_ATTRIBUTE} {self.data_id} is not 16-bit")
        if self.freshness_bits % 8 or not 8 <= self.freshness_bits <= FULL_FRESHNESS_BITS:
            raise ValueError(
                f"{where}: {FRESHNESS_LENGTH_ATTRIBUTE} {self.freshness_bits} is not a "
                f"multiple of 8 in 8..{FULL_FRESHNESS_BITS}"
            )
        if self.mac_bits % 8 or not 8 <= self.mac_bits <= 128:
            raise ValueError(
                f"{where}: {MAC_LENGTH_ATTRIBUTE} {self.mac_bits} is not a multiple of 8 in 8..128"
            )
        if self.secured_length not in CAN_FD_LENGTHS:
            raise ValueError(
                f"{where}: {self.authentic_length} + {self.freshness_bits // 8} + "
                f"{self.mac_bits // 8} = {self.secured_length} bytes is not a CAN FD length "
                f"({', '.join(str(n) for n in sorted(CAN_FD_LENGTHS) if n > 8)})"
            )

    @property
    def secured_length(self) -> int:
        """Length of the Secured I-PDU on the wire, bytes."""
        return self.authentic_length + (self.freshness_bits + self.mac_bits) // 8


@dataclass(frozen=True, slots=True)
class SecOCKeys:
    """The AES-128 keys of the secured messages (see :func:`load_keys`).

    Attributes
    ----------
    default : bytes or None
        The key of every message without its own.
    messages : Mapping[str, bytes]
        Per message name, its own key.
    source : str
        Where the keys came from (a path), for messages; never the key material.
    """

    default: bytes | None = None
    messages: Mapping[str, bytes] = field(default_factory=dict)
    source: str = "<keys>"

    def key_for(self, name: str) -> bytes | None:
        """The key of message ``name`` (its own, else the default), ``None`` without one."""
        return self.messages.get(name, self.default)


@dataclass(frozen=True, slots=True)
class SecOCSettings:
    """What a codec needs to secure frames.

    Attributes
    ----------
    keys : SecOCKeys
        The keys.
    messages : tuple of str
        The secured messages; empty: every message of the DBC with a ``SecOCDataId``.
    window : int
        Acceptance window of the receivers: how far, in freshness values, a frame may be
        ahead of the last accepted one (:class:`FreshnessManager`).
    freshness : FreshnessState, optional
        Freshness to start from (a restarted node's persisted counters); default all 0.
    """

    keys: SecOCKeys
    messages: tuple[str, ...] = ()
    window: int = 1024
    freshness: FreshnessState | None = None


def _parse_key(text: object, where: str) -> bytes:
    """A 128-bit key from 32 hex digits; the error never shows the value."""
    if not isinstance(text, str):
        raise ConfigError(f"{where}: a key is a string of 32 hex digits")
    digits = text.strip().removeprefix("0x").replace("_", "")
    try:
        raw = bytes.fromhex(digits)
    except ValueError:
        raise ConfigError(f"{where}: not hex digits (a key is 32 hex digits)") from None
    if len(raw) != KEY_BYTES:
        raise ConfigError(f"{where}: {len(raw) * 8} bits, an AES-128 key has 128 (32 hex digits)")
    return raw


def load_keys(path: str | Path) -> SecOCKeys:
    """Read a SecOC key file (TOML).

    The file holds one key for every secured message, a key per message, or both (a
    message's own key wins)::

        key = "000102030405060708090a0b0c0d0e0f"     # 32 hex digits: AES-128

        [messages]
        TorqueRequest = "2b7e151628aed2a6abf7158809cf4f3c"

    Parameters
    ----------
    path : path
        The key file. It should be readable by its owner only (``chmod 600``); otherwise a
        :class:`SecOCKeyWarning` is issued, once per file in a process.

    Returns
    -------
    SecOCKeys

    Raises
    ------
    ConfigError
        One line: a file that cannot be read, is not TOML, has an unknown key, a value that
        is not 32 hex digits, or no key at all. The message never contains key material.
        (The ``[messages]`` names are matched against the DBC's secured messages where the
        codec is built: :class:`SecOC` refuses one that names none.)
    """
    p = Path(path)
    try:
        st = p.stat()
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read SecOC key file {str(p)!r}: {exc.strerror}") from None
    try:
        tree: dict[str, Any] = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"SecOC key file {str(p)!r} is not UTF-8 text (byte {exc.start})"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"SecOC key file {str(p)!r} is not valid TOML: {exc}") from None
    unknown = sorted(set(tree) - {"key", "messages"})
    if unknown:
        raise ConfigError(
            f"SecOC key file {str(p)!r}: unknown entry {unknown[0]!r} (expected key, [messages])"
        )
    default = None
    if "key" in tree:
        default = _parse_key(tree["key"], f"SecOC key file {str(p)!r}: key")
    table = tree.get("messages", {})
    if not isinstance(table, dict):
        raise ConfigError(f"SecOC key file {str(p)!r}: messages must be a table")
    per = {
        str(n): _parse_key(v, f"SecOC key file {str(p)!r}: messages.{n}") for n, v in table.items()
    }
    if default is None and not per:
        raise ConfigError(f"SecOC key file {str(p)!r} holds no key (key = … or [messages])")
    if os.name == "posix" and stat.S_IMODE(st.st_mode) & 0o077 and _first_warning(p):
        warnings.warn(
            f"SecOC key file {str(p)!r} is readable by group or others (mode "
            f"{stat.S_IMODE(st.st_mode):04o}): chmod 600 it",
            SecOCKeyWarning,
            stacklevel=2,
        )
    return SecOCKeys(default=default, messages=per, source=str(p))


def _first_warning(path: Path) -> bool:
    """True the first time this process warns about ``path`` (every node of a bench loads
    the same file: one warning, not one per node)."""
    where = os.path.realpath(path)
    if where in _warned:
        return False
    _warned.add(where)
    return True


def _unknown_message(keys: SecOCKeys, secured: Iterable[str]) -> str | None:
    """Why a ``[messages]`` entry names no secured message (None: every one does). Its key
    would never be used: the message meant to have its own would go with the shared key,
    or unsecured."""
    names = sorted(secured)
    for name in keys.messages:
        if name in names:
            continue
        close = difflib.get_close_matches(name, names, n=1)
        hint = f"did you mean {close[0]}?" if close else f"secured: {', '.join(names)}"
        return (
            f"SecOC key file {keys.source!r}: [messages] {name[:64]!r} is not a secured "
            f"message ({hint})"
        )
    return None


@dataclass
class FreshnessState(Report):
    """The freshness of one node, as a persistent store would keep it (AUTOSAR keeps it in
    NVM so that a restarted ECU neither reuses its own values nor accepts old ones).

    Attributes
    ----------
    sent : dict of str to int
        Per message, the last freshness value this node sent (0: none yet).
    accepted : dict of str to int
        Per message, the last freshness value this node accepted (0: none yet).
    """

    sent: dict[str, int] = field(default_factory=dict)
    accepted: dict[str, int] = field(default_factory=dict)


class FreshnessManager:
    """Freshness values of one node: a counter per sent message, the last accepted value
    per received message (the module docstring gives the rule).

    Parameters
    ----------
    window : int
        Acceptance window: a received value is accepted only if it is greater than the last
        accepted and at most ``window`` values after it (≥ 1).
    state : FreshnessState, optional
        Where to start (a node restarted with its persisted freshness); default all 0.
    """

    def __init__(self, window: int = 1024, state: FreshnessState | None = None) -> None:
        if window < 1:
            raise ValueError(f"freshness window {window} must be at least 1")
        self.window = int(window)
        self._sent: dict[str, int] = dict(state.sent) if state is not None else {}
        self._accepted: dict[str, int] = dict(state.accepted) if state is not None else {}

    def next_value(self, name: str) -> int:
        """Advance and return the freshness value of the next frame of ``name`` sent.

        Raises
        ------
        OverflowError
            After 2^64 − 1 frames (the sender must not reuse a value; unreachable at any
            real frame rate).
        """
        fv = self._sent.get(name, 0) + 1
        if fv > _FV_MAX:
            raise OverflowError(f"{name}: the 64-bit freshness value is exhausted")
        self._sent[name] = fv
        return fv

    def last_accepted(self, name: str) -> int:
        """The last freshness value accepted for ``name`` (0: none yet)."""
        return self._accepted.get(name, 0)

    def candidates(self, name: str, truncated: int, bits: int) -> range:
        """The full freshness values a received frame of ``name`` with the ``bits`` low bits
        ``truncated`` may carry, in the order to try them: all greater than the last
        accepted and within the window (empty when none is)."""
        latest = self._accepted.get(name, 0)
        step = 1 << bits
        base = (latest & ~(step - 1)) | (truncated & (step - 1))
        if base <= latest:
            base += step
        stop = min(latest + self.window, _FV_MAX) + 1
        return range(base, max(base, stop), step)

    def accept(self, name: str, value: int) -> None:
        """Record ``value`` as the last accepted freshness value of ``name`` (after its MAC
        verified); a value not greater than the last is ignored."""
        if value > self._accepted.get(name, 0):
            self._accepted[name] = value

    def state(self) -> FreshnessState:
        """A snapshot of the counters (to persist and restore)."""
        return FreshnessState(sent=dict(self._sent), accepted=dict(self._accepted))

    def restore(self, state: FreshnessState) -> None:
        """Set the counters back to ``state`` (a snapshot of this manager)."""
        self._sent = dict(state.sent)
        self._accepted = dict(state.accepted)


class SecOC:
    """Signs and verifies the Secured I-PDUs of one node.

    Parameters
    ----------
    layouts : mapping of str to SecuredLayout
        The secured messages.
    keys : SecOCKeys
        A key for each of them.
    window : int
        Acceptance window of the freshness manager.
    state : FreshnessState, optional
        Freshness to start from.

    Raises
    ------
    ConfigError
        A secured message without a key, or a key for a message that is not secured (a
        misspelt name: its key would never be used).
    """

    def __init__(
        self,
        layouts: Mapping[str, SecuredLayout],
        keys: SecOCKeys,
        *,
        window: int = 1024,
        state: FreshnessState | None = None,
    ) -> None:
        self.layouts = dict(layouts)
        unknown = _unknown_message(keys, self.layouts)
        if unknown is not None:
            raise ConfigError(unknown)
        self.freshness = FreshnessManager(window, state)
        # A keyed CMAC per message: copy() of it costs a third of keying a new one.
        self._cmac: dict[str, CMAC] = {}
        for name in self.layouts:
            key = keys.key_for(name)
            if key is None:
                raise ConfigError(
                    f"SecOC key file {keys.source!r} has no key for {name} (and no default key)"
                )
            self._cmac[name] = _keyed_cmac(key)
        self._prefix = {n: lay.data_id.to_bytes(2, "big") for n, lay in self.layouts.items()}
        # Per message, what the receive path needs, computed once: (secured length,
        # authentic length, end of the FV field, FV bits, Data ID bytes, keyed CMAC).
        self._rx: dict[str, tuple[int, int, int, int, bytes, CMAC]] = {
            n: (
                lay.secured_length,
                lay.authentic_length,
                lay.authentic_length + lay.freshness_bits // 8,
                lay.freshness_bits,
                self._prefix[n],
                self._cmac[n],
            )
            for n, lay in self.layouts.items()
        }

    @property
    def names(self) -> Iterable[str]:
        """The secured messages."""
        return self.layouts.keys()

    def mac(self, name: str, authentic: bytes | bytearray, freshness: int) -> bytes:
        """The full 16-byte CMAC over Data ID ‖ ``authentic`` ‖ the full ``freshness``."""
        c = self._cmac[name].copy()
        c.update(self._prefix[name] + bytes(authentic) + freshness.to_bytes(8, "big"))
        return c.finalize()

    def secure(self, name: str, authentic: bytes | bytearray) -> bytearray:
        """The Secured I-PDU of ``authentic``: it, the truncated freshness value of the next
        frame of ``name``, and the truncated MAC."""
        lay = self.layouts[name]
        fv = self.freshness.next_value(name)
        nf = lay.freshness_bits // 8
        tag = self.mac(name, authentic, fv)
        out = bytearray(authentic)
        out += (fv & ((1 << lay.freshness_bits) - 1)).to_bytes(nf, "big")
        out += tag[: lay.mac_bits // 8]
        return out

    def verify(self, name: str, secured: bytes | bytearray) -> bool:
        """Check a received Secured I-PDU of ``name`` (of the layout's length); on success
        its freshness value becomes the last accepted. Never raises for any input."""
        plan = self._rx.get(name)
        if plan is None or len(secured) != plan[0]:
            return False
        _, n, end_fv, bits, prefix, keyed = plan
        head = prefix + secured[:n]
        received = secured[end_fv:]
        fm = self.freshness
        for fv in fm.candidates(name, int.from_bytes(secured[n:end_fv], "big"), bits):
            c = keyed.copy()
            c.update(head + fv.to_bytes(8, "big"))
            if hmac.compare_digest(c.finalize()[: len(received)], received):
                fm.accept(name, fv)
                return True
        return False
