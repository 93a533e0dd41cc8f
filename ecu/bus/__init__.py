"""CAN bus layer of the ECU: the DBC-driven frame codec with AUTOSAR E2E profile 1 protection.

See :mod:`ecu.bus.codec`; the CAN matrix is ``dbc/engine.dbc``. The codec (and with it
python-can and cantools) is imported on first use of one of its names here, so that
``ecu.bus.frames``, the frame vocabulary, stays light for the tools that need only it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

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


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(importlib.import_module("ecu.bus.codec"), name)
    raise AttributeError(f"module 'ecu.bus' has no attribute {name!r}")
