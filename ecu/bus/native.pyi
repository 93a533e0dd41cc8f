"""Types of the compiled :mod:`ecu.bus.native` (its source is ``native.pyx``)."""

from collections.abc import Callable, Sequence
from typing import Any

import can

class NativePacker:
    fallback: Callable[[object], can.Message]
    def __init__(
        self,
        name: str,
        attrs: Sequence[tuple[str, bool]],
        fields: Sequence[tuple[int, int, int, float, float, float, float, int, int]],
        frame_id: int,
        is_extended: bool,
        length: int,
        e2e: bool,
        counter_byte: int,
        data_id: int,
        counter_max: int,
        stroke_wrap: int,
        counters: dict[str, int],
        protect: Callable[[bytearray, int], object],
        message: type[can.Message],
        fallback: Callable[[object], can.Message],
    ) -> None: ...
    def __call__(self, frame: object) -> can.Message: ...

class NativeDecoder:
    def __init__(
        self,
        name: str,
        plan: Sequence[tuple[object, ...]],
        layout: Sequence[tuple[str, int]] | None,
        frame_cls: type | None,
        decoded_cls: type,
        ok: object,
        out_of_range: object,
        e2e: bool,
        fallback: Callable[[int, int, int | None, float], Any],
    ) -> None: ...
    fallback: Callable[[int, int, int | None, float], Any]
    def __call__(self, word: int, arb: int, ctr: int | None, ts: float) -> Any: ...
