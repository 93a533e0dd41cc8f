"""Per-frame cost of the frame codec against plain cantools.

Run as ``python benchmarks/bench_codec.py`` or call :func:`run`. Each figure is the minimum
over several repeats of the mean time per call inside one repeat (``time.perf_counter_ns``),
in µs; the minimum is the least noisy estimate on a shared machine. Ratios are taken within
one run.

Measured (all on ``EngineAir``, the 3-signal plant frame):

* ``codec_encode`` / ``codec_decode`` — :class:`ecu.bus.codec.FrameCodec` hot path, including
  the E2E P01 CRC (autosar-e2e) and building / reading the ``can.Message``; the decoder is
  cantools' ``Message.decode`` behind the E2E and range checks and the typed value, the
  encoder the compiled packer (``codec_pack_typed``: the same from a typed frame);
* ``cantools_encode_strict`` / ``cantools_encode_nonstrict`` — ``Message.encode`` with
  ``strict=True`` (range and signal-set validation) and ``strict=False``, payload only;
* ``cantools_decode_choices`` / ``cantools_decode_raw_choices`` — ``Message.decode`` with
  ``decode_choices=True`` / ``False``, payload only;
* ``e2e_protect`` / ``e2e_check`` — the CRC alone.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import e2e

try:
    from ecu.bus.codec import FrameCodec
except ModuleNotFoundError:  # run as a plain script from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from ecu.bus.codec import FrameCodec
from ecu.bus.frames import LAYOUTS, EngineAir, ThrottleAirCommand

TYPED = EngineAir(4321, 456.78, 1500.25)
FRAME = EngineAir.NAME
SIGNALS = LAYOUTS[FRAME].to_signals(TYPED)


def _per_call_us(fn: Callable[[], object], number: int, repeat: int) -> float:
    """Minimum over ``repeat`` runs of the mean cost of ``fn()`` over ``number`` calls [µs]."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter_ns() - t0) / number)
    return best / 1000.0


def run(number: int = 5000, repeat: int = 7) -> dict[str, float]:
    """Measure the per-frame costs.

    Parameters
    ----------
    number : int
        Calls per repeat.
    repeat : int
        Repeats; the minimum is reported.

    Returns
    -------
    dict of str to float
        Costs in µs per frame (keys ending ``_us``) and ratios (keys ending ``_ratio``).
    """
    codec = FrameCodec()
    message = codec.database.get_message_by_name(FRAME)
    data_id = codec.data_id(FRAME)
    frame = codec.encode(FRAME, SIGNALS, counter=3)
    payload = bytes(frame.data)
    full = {**SIGNALS, "Crc": payload[0], "Counter": 3}
    buf = bytearray(payload)
    # a frame with a value table, for decode_choices to have something to do
    cmd = codec.database.get_message_by_name(ThrottleAirCommand.NAME)
    cmd_payload = bytes(codec.pack(ThrottleAirCommand(1, 250.0, 2)).data)
    assert codec.decode(frame).ok

    cases: dict[str, Callable[[], object]] = {
        "codec_encode": lambda: codec.encode(FRAME, SIGNALS),
        "codec_pack_typed": lambda: codec.pack(TYPED),
        "codec_decode": lambda: codec.decode(frame),
        "cantools_encode_strict": lambda: message.encode(full, strict=True),
        "cantools_encode_nonstrict": lambda: message.encode(full, strict=False),
        "cantools_decode_choices": lambda: message.decode(payload, decode_choices=True),
        "cantools_decode_raw_choices": lambda: message.decode(payload, decode_choices=False),
        "cantools_decode_choices_mode_frame": lambda: cmd.decode(cmd_payload),
        "cantools_decode_raw_choices_mode_frame": lambda: cmd.decode(
            cmd_payload, decode_choices=False
        ),
        "e2e_protect": lambda: e2e.p01.e2e_p01_protect(buf, data_id, increment_counter=False),
        "e2e_check": lambda: e2e.p01.e2e_p01_check(buf, data_id),
        "can_message": lambda: can.Message(
            arbitration_id=0x101, is_extended_id=False, dlc=8, data=buf
        ),
    }
    res = {f"{k}_us": _per_call_us(fn, number, repeat) for k, fn in cases.items()}
    strict_cost = res["cantools_encode_strict_us"] - res["cantools_encode_nonstrict_us"]
    res["cantools_strict_validation_us"] = strict_cost
    res["cantools_encode_strict_over_nonstrict_ratio"] = (
        res["cantools_encode_strict_us"] / res["cantools_encode_nonstrict_us"]
    )
    res["cantools_decode_choices_over_raw_ratio"] = (
        res["cantools_decode_choices_mode_frame_us"]
        / res["cantools_decode_raw_choices_mode_frame_us"]
    )
    # cantools figures are payload only; add the CRC and the can.Message the codec also does
    res["codec_encode_over_cantools_strict_plus_e2e_ratio"] = res["codec_encode_us"] / (
        res["cantools_encode_strict_us"] + res["e2e_protect_us"] + res["can_message_us"]
    )
    res["codec_encode_over_cantools_nonstrict_plus_e2e_ratio"] = res["codec_encode_us"] / (
        res["cantools_encode_nonstrict_us"] + res["e2e_protect_us"] + res["can_message_us"]
    )
    res["codec_decode_over_cantools_plus_e2e_ratio"] = res["codec_decode_us"] / (
        res["cantools_decode_raw_choices_us"] + res["e2e_check_us"]
    )
    return res


def main() -> None:
    """Print the figures of :func:`run`."""
    res = run()
    width = max(map(len, res))
    for key, value in res.items():
        unit = "µs" if key.endswith("_us") else "x"
        print(f"{key:<{width}}  {value:8.3f} {unit}")


if __name__ == "__main__":
    main()
