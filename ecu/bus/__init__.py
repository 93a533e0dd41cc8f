"""CAN bus layer of the ECU: the DBC-driven frame codec with AUTOSAR E2E profile 1 protection.

See :mod:`ecu.bus.codec`; the CAN matrix is ``dbc/engine.dbc``. The codec (and with it
python-can and cantools) is imported on first use of one of its names here, so that
``ecu.bus.frames``, the frame vocabulary, stays light for the tools that need only it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecu.lazy import lazy_exports

if TYPE_CHECKING:
    from ecu.bus.codec import (
        COUNTER_SIGNAL_SUFFIX,
        CRC_SIGNAL_SUFFIX,
        DATA_ID_ATTRIBUTE,
        DEFAULT_DBC_PATH,
        P01_COUNTER_MAX,
        CodecError,
        DbcLayoutError,
        DecodedFrame,
        DecodeStatus,
        EncodeError,
        FrameCodec,
        UnknownNameError,
    )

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


__getattr__, __dir__ = lazy_exports(__name__, dict.fromkeys(__all__, "ecu.bus.codec"))
