"""What the ECU sends must fit the CAN matrix it sends on.

The codec clamps a value outside its signal's range to the range (cantools and the signal
plans alike, :class:`~ecu.bus.codec.FrameCodec` with ``strict=False``): on a matrix whose
command signal spans [0, 5] mg a commanded 250 mg would go out as 5 mg without a word. So
the ranges the configuration lets the ECU send are checked against the matrix once, when
the ECU is built on it (:func:`check_sent_ranges`): the command's air against
``actuator.air_min_mg … air_max_mg``, the spark efficiency against ``spark.efficiency_min
… 1`` (with the ignition path), the mode against the ECU's modes. A narrower signal is
refused in one line, before anything is sent.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EcuStatus, IgnitionCommand, ThrottleAirCommand, signal
from ecu.bus.matrix import MappedCodec
from ecu.control import Mode
from ecu.errors import ConfigError

if TYPE_CHECKING:
    from ecu.config import Config

_Sent = tuple[tuple[float, float], str, str]  # the values, their unit, where they come from


class SentSignal(NamedTuple):
    """A signal the ECU sends: what the matrix carries and what the ECU may send on it, in
    the ECU's unit (the signal's value × ``factor`` of a user's mapping)."""

    name: str
    """``Message.Signal``."""
    carried: tuple[float, float]
    """The signal's DBC range, within what its raw integers can hold."""
    sent: tuple[float, float]
    """The values the configuration lets the ECU send on it."""
    unit: str
    source: str
    """Where ``sent`` comes from (configuration keys)."""

    def fits(self) -> bool:
        """The matrix carries every value the ECU may send."""
        return self.carried[0] <= self.sent[0] and self.sent[1] <= self.carried[1]


def carried_range(
    codec: FrameCodec, message: str, name: str, factor: float = 1.0
) -> tuple[float, float]:
    """The values a signal can carry: its DBC (minimum, maximum) within the span of its raw
    integers (a packer clamps to both), times ``factor``."""
    lo, hi = codec.signal_range(message, name)
    sig = codec.database.get_message_by_name(message).get_signal_by_name(name)
    if not sig.is_float:
        n = int(sig.length)
        raw = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)
        ends = sorted(r * float(sig.scale) + float(sig.offset) for r in raw)
        lo, hi = max(lo, ends[0]), min(hi, ends[1])
    a, b = sorted((lo * factor, hi * factor))
    return a, b


def sent_signals(codec: FrameCodec | MappedCodec, cfg: Config) -> list[SentSignal]:
    """The signals the ECU built on ``codec`` with ``cfg`` sends, with their ranges."""
    a = cfg.actuator
    air: _Sent = ((a.air_min_mg, a.air_max_mg), "mg", "actuator.air_min_mg … actuator.air_max_mg")
    modes: _Sent = ((float(min(Mode)), float(max(Mode))), "", "the ECU's modes")
    eta: _Sent = ((cfg.spark.efficiency_min, 1.0), "", "spark.efficiency_min … 1")
    routes: list[tuple[str, str, float, _Sent]] = []
    if isinstance(codec, MappedCodec):
        base = codec.codec
        message, air_signal, mode_signal, factor = codec.command_signals()
        routes.append((message, air_signal, factor, air))
        if mode_signal is not None:
            routes.append((message, mode_signal, 1.0, modes))
    else:
        base = codec
        cmd = ThrottleAirCommand.NAME
        routes.append((cmd, signal(ThrottleAirCommand, "air_mg"), 1.0, air))
        routes.append((cmd, signal(ThrottleAirCommand, "mode"), 1.0, modes))
        names = codec.message_names()
        if cfg.spark.enabled and IgnitionCommand.NAME in names:
            ign = IgnitionCommand.NAME
            routes.append((ign, signal(IgnitionCommand, "efficiency"), 1.0, eta))
            routes.append((ign, signal(IgnitionCommand, "mode"), 1.0, modes))
        if EcuStatus.NAME in names:
            routes.append((EcuStatus.NAME, signal(EcuStatus, "mode"), 1.0, modes))
    return [
        SentSignal(f"{m}.{s}", carried_range(base, m, s, f), sent, unit, source)
        for m, s, f, (sent, unit, source) in routes
    ]


def check_sent_ranges(codec: FrameCodec | MappedCodec, cfg: Config) -> None:
    """Refuse a matrix that would clamp what the ECU sends (see the module docstring).

    Raises
    ------
    ConfigError
        One line: the first signal narrower than its configured range, both ranges and
        the keys to change.
    """
    for s in sent_signals(codec, cfg):
        if not s.fits():
            u = f" {s.unit}" if s.unit else ""
            raise ConfigError(
                f"{s.name} carries [{s.carried[0]:g}, {s.carried[1]:g}]{u} in "
                f"{_dbc_name(codec)}, narrower than [{s.sent[0]:g}, {s.sent[1]:g}]{u} "
                f"({s.source}): the ECU's values would be clamped on the bus; widen the "
                "signal in the DBC or narrow the configuration"
            )


def _dbc_name(codec: FrameCodec | MappedCodec) -> str:
    return (codec.codec if isinstance(codec, MappedCodec) else codec).dbc_path.name
