"""The frame object the codec makes: a :class:`can.Message` whose deep copy is cheap.

python-can's ``virtual`` interface hands every receiver its own deep copy of a sent frame
(``copy.deepcopy`` per receiver, so that one node cannot change what another received).
``can.Message.__deepcopy__`` builds the copy through the keyword ``__init__`` and deep-copies
the payload through ``copy``'s reduce protocol: about 6 µs a receiver, which on the
in-process bench (10 deliveries a stroke) is a quarter of all the time a stroke takes.

:class:`BusMessage` is a ``can.Message`` in every respect (no field added, same slots, same
``__init__``, equality and formatting); only its ``__deepcopy__`` is written out: a new
object with the same field values and its own copy of the payload, which is what
python-can's deep copy gives (``tests/test_bus_message.py`` compares the two field by field).
On every other interface (SocketCAN, a log writer) nothing is copied, and nothing changes.
"""

from __future__ import annotations

from copy import deepcopy
from typing import Any

import can

_new = object.__new__
_IMMUTABLE_CHANNEL = (str, int, type(None))
"""Channel types whose deep copy is the object itself (what python-can's buses put there)."""


class BusMessage(can.Message):
    """A :class:`can.Message` with a fast, equivalent ``__deepcopy__``."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> BusMessage:
        m: BusMessage = _new(BusMessage)
        m.timestamp = self.timestamp
        m.arbitration_id = self.arbitration_id
        m.is_extended_id = self.is_extended_id
        m.is_remote_frame = self.is_remote_frame
        m.is_error_frame = self.is_error_frame
        channel = self.channel
        m.channel = channel if type(channel) in _IMMUTABLE_CHANNEL else deepcopy(channel, memo)
        m.dlc = self.dlc
        data = self.data  # (a remote frame's copy has no payload, as python-can's has none)
        m.data = bytearray() if data is None or self.is_remote_frame else bytearray(data)
        m.is_fd = self.is_fd
        m.is_rx = self.is_rx
        m.bitrate_switch = self.bitrate_switch
        m.error_state_indicator = self.error_state_indicator
        return m
