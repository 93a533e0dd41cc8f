"""The frame object the codec makes: a :class:`can.Message` whose deep copy is cheap.

python-can's ``virtual`` interface hands every receiver its own deep copy of a sent frame
(``copy.deepcopy`` per receiver, so that one node cannot change what another received).
``can.Message.__deepcopy__`` builds the copy through the keyword ``__init__`` and deep-copies
the payload through ``copy``'s reduce protocol: 4.2 µs a copy (``timeit``, best of 5; 6 µs on
a loaded machine), against 1.1 µs for this class's. ``hil bench`` on the virtual bus makes
ten copies a stroke.

:class:`BusMessage` is a ``can.Message`` (no field added, same slots, same ``__init__``,
equality and formatting); only its ``__copy__`` and ``__deepcopy__`` are written out — the
same field values, and for the deep copy its own copy of the payload — and give what
python-can's give, in its class (``tests/test_bus_message.py`` compares them field by field
and type by type). A pickle of one names ``ecu.bus.message.BusMessage``.
On every other interface (SocketCAN, a log writer) nothing is copied, and nothing changes.
"""

from __future__ import annotations

from copy import deepcopy
from typing import Any

import can

_IMMUTABLE_CHANNEL = (str, int, type(None))
"""Channel types whose deep copy is the object itself (what python-can's buses put there)."""


class BusMessage(can.Message):
    """A :class:`can.Message` with fast, equivalent ``__copy__`` and ``__deepcopy__``."""

    __slots__ = ()

    def _copied(self, channel: Any, data: Any) -> BusMessage:
        """A new frame with this one's fields, ``channel`` and ``data`` (which python-can's
        ``__init__`` would have turned into: no payload for a remote frame, a bytearray
        kept as it is, anything else made one; a missing ``dlc`` the payload's length)."""
        m: BusMessage = object.__new__(BusMessage)  # every slot is set below
        m.timestamp = self.timestamp
        m.arbitration_id = self.arbitration_id
        m.is_extended_id = self.is_extended_id
        m.is_remote_frame = self.is_remote_frame
        m.is_error_frame = self.is_error_frame
        m.channel = channel
        if data is None or self.is_remote_frame:
            data = bytearray()
        elif not isinstance(data, bytearray):
            data = bytearray(data)
        m.data = data
        m.dlc = len(data) if self.dlc is None else self.dlc
        m.is_fd = self.is_fd
        m.is_rx = self.is_rx
        m.bitrate_switch = self.bitrate_switch
        m.error_state_indicator = self.error_state_indicator
        return m

    def __copy__(self) -> BusMessage:
        return self._copied(self.channel, self.data)  # (the payload shared, as python-can's)

    def __deepcopy__(self, memo: dict[int, Any] | None) -> BusMessage:
        channel = self.channel
        if type(channel) not in _IMMUTABLE_CHANNEL:
            channel = deepcopy(channel, memo)
        data = self.data
        if type(data) is bytearray and not memo:
            data = bytearray(data)  # the usual case: a frame copied on its own
        elif data is not None and not self.is_remote_frame:
            # Inside a larger copy (which may hold this payload elsewhere too), or a payload
            # of another type: copied as python-can copies it.
            data = deepcopy(data, memo)
        return self._copied(channel, data)
