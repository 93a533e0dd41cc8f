"""The in-process bench's bus: a python-can interface for nodes that share one process.

python-can's ``virtual`` interface serves nodes in one process through ``queue.Queue``
(a lock and a condition variable per frame and receiver) and ``copy.deepcopy``: most of
a lockstep bench's transport. :class:`LocalBus` keeps its rules — every other bus on the
channel receives its own deep copy of each frame sent, stamped with the time of sending
(``preserve_timestamps``: the sender's), its ``channel`` and ``is_rx``; frames arrive in
the order sent; ``receive_own_messages`` as python-can's — with a ``queue.SimpleQueue``
per receiver and the frame's own ``__deepcopy__``. It has no bounded receive queue
(``rx_queue_size``) and detects no configurations.

It is a python-can interface registered by the package's entry point (group
``can.interface``) as :data:`INTERFACE`: ``can.Bus(interface="ecu_dob_local", channel=…)``.
The in-process bench (``hil bench`` on ``virtual``) runs its three nodes on it where
python-can knows it (:func:`in_process_interface`), else on ``virtual``: the same frames
either way (``tests/test_bench.py``).
"""

from __future__ import annotations

import threading
import time
from queue import Empty, SimpleQueue
from typing import Any, Final

import can

INTERFACE: Final[str] = "ecu_dob_local"
"""The interface's name for ``can.Bus(interface=…)``."""

_channels: dict[Any, list[SimpleQueue[can.Message]]] = {}
_channels_lock = threading.Lock()


def in_process_interface() -> str:
    """The interface the in-process bench opens: :data:`INTERFACE` where python-can has it
    registered (an install of this package), else ``virtual``."""
    return INTERFACE if INTERFACE in can.interfaces.BACKENDS else "virtual"


class LocalBus(can.BusABC):
    """Buses of one channel in one process (python-can's ``virtual`` rules, lighter).

    Parameters
    ----------
    channel : hashable
        Buses opened with the same channel hear each other.
    receive_own_messages : bool
        A bus also receives what it sends.
    preserve_timestamps : bool
        Receivers get the sender's timestamp instead of the time of sending.
    **kwargs
        Passed to :class:`can.BusABC` (``can_filters``, …); bus settings such as ``fd`` or
        ``bitrate`` are accepted and mean nothing here.
    """

    def __init__(
        self,
        channel: Any = "channel-0",
        receive_own_messages: bool = False,
        preserve_timestamps: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_id = channel
        self.channel_info = f"in-process bus channel {channel}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._queue: SimpleQueue[can.Message] = SimpleQueue()
        self._open = True
        with _channels_lock:
            self._peers = _channels.setdefault(channel, [])
            self._peers.append(self._queue)

    def _check_open(self) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_open()
        q = self._queue
        if timeout is not None and timeout <= 0 and q.empty():
            return None, False
        try:
            return q.get(timeout=timeout), False
        except Empty:
            return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Every other bus of the channel (and this one with ``receive_own_messages``)
        receives its own copy of ``msg``."""
        self._check_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        own = self._queue
        for q in self._peers:
            if q is own and not self.receive_own_messages:
                continue
            copy = msg.__deepcopy__({})
            copy.timestamp = timestamp
            copy.channel = self.channel_id
            copy.is_rx = q is not own
            q.put(copy)

    def shutdown(self) -> None:
        super().shutdown()
        if self._open:
            self._open = False
            with _channels_lock:
                self._peers.remove(self._queue)
                if not self._peers:
                    del _channels[self.channel_id]
