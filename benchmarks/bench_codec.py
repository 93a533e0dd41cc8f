"""Per-frame cost of the frame codec against plain cantools.

Run as ``python benchmarks/bench_codec.py`` or call :func:`run`. Each figure is the minimum
over several repeats of the mean time per call inside one repeat (``time.perf_counter_ns``),
in µs; the minimum is the least noisy estimate on a shared machine. Ratios are taken within
one run.

Measured (all on ``EngineAir``, the 3-signal plant frame):

* ``codec_encode`` / ``codec_decode`` — :class:`ecu.bus.codec.FrameCodec` hot path, including
  the E2E P01 CRC (autosar-e2e) and building / reading the ``can.Message``, the payload
  packed and unpacked by the message's signal plan (:mod:`ecu.bus.plans`;
  ``codec_pack_typed``: the same from a typed frame); ``*_cantools`` the same codec with
  cantools packing and unpacking (``FrameCodec(compiled=False)``, the reference path), and
  ``plan_*_speedup`` what the plan buys;
* ``cantools_encode_strict`` / ``cantools_encode_nonstrict`` — ``Message.encode`` with
  ``strict=True`` (range and signal-set validation) and ``strict=False``, payload only;
* ``cantools_decode_choices`` / ``cantools_decode_raw_choices`` — ``Message.decode`` with
  ``decode_choices=True`` / ``False``, payload only;
* ``e2e_protect`` / ``e2e_check`` — the CRC alone;
* ``secoc_*`` — authenticated frames (``bus.secoc``, AUTOSAR SecOC profile 1 style:
  AES-128-CMAC truncated to 24 bits, 8-bit freshness, a 12-byte CAN FD frame):
  ``secoc_sign`` / ``secoc_verify`` the SecOC step alone (freshness and one CMAC),
  ``secoc_pack_typed`` / ``secoc_decode`` the whole codec path of a secured frame (each
  decoded frame a new one: a repeated frame would be a replay), ``secoc_decode_forged`` a
  frame with a valid CRC and a wrong MAC (the receiver tries every freshness value its
  window allows: 4 CMACs at the default window of 1024). ``plain_decode_stream`` is the
  unsecured decode measured the same way (a stream of frames), for the ratio.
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
from ecu.bus.secoc import SecOCKeys, SecOCSettings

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


def _stream_us(make: Callable[[int], Callable[[], object]], number: int, repeat: int) -> float:
    """As :func:`_per_call_us`, with ``make(number)`` setting up each repeat untimed (a fresh
    receiver and the frames it will see) and returning the call to time [µs]."""
    best = float("inf")
    for _ in range(repeat):
        fn = make(number)
        t0 = time.perf_counter_ns()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter_ns() - t0) / number)
    return best / 1000.0


def _secoc_cases(number: int, repeat: int) -> dict[str, float]:
    """The SecOC figures (µs per frame), on ``EngineAir`` as the others."""
    settings = SecOCSettings(SecOCKeys(default=bytes(range(16))))
    tx = FrameCodec(secoc=settings)
    plain = FrameCodec()
    sec = tx.secoc
    assert sec is not None
    authentic = bytearray(plain.pack(TYPED).data)

    def frames(codec: FrameCodec, n: int) -> list[can.Message]:
        return [codec.pack(TYPED) for _ in range(n)]

    def decoding(
        codec_of: Callable[[], FrameCodec], sender: FrameCodec
    ) -> Callable[[int], Callable[[], object]]:
        def make(n: int) -> Callable[[], object]:
            rx = codec_of()
            it = iter(frames(sender, n))
            decode = rx.decode
            return lambda: decode(next(it))

        return make

    def verifying(n: int) -> Callable[[], object]:
        rx = FrameCodec(secoc=settings).secoc
        assert rx is not None
        it = iter([bytes(m.data) for m in frames(FrameCodec(secoc=settings), n)])
        return lambda: rx.verify(FRAME, next(it))

    def forged(n: int) -> Callable[[], object]:
        rx = FrameCodec(secoc=settings)
        bad = tx.pack(TYPED)
        bad.data[-1] ^= 0xFF  # a valid CRC, a wrong MAC: fails at every candidate
        return lambda: rx.decode(bad)

    check = FrameCodec(secoc=settings)
    assert check.decode(FrameCodec(secoc=settings).pack(TYPED)).ok
    res = {
        "secoc_sign_us": _per_call_us(lambda: sec.secure(FRAME, authentic), number, repeat),
        "secoc_verify_us": _stream_us(verifying, number, repeat),
        "secoc_pack_typed_us": _per_call_us(lambda: tx.pack(TYPED), number, repeat),
        "secoc_decode_us": _stream_us(
            decoding(lambda: FrameCodec(secoc=settings), FrameCodec(secoc=settings)),
            number,
            repeat,
        ),
        "plain_decode_stream_us": _stream_us(decoding(FrameCodec, plain), number, repeat),
        "secoc_decode_forged_us": _stream_us(forged, number, repeat),
    }
    return res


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
    reference = FrameCodec(compiled=False)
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
        "codec_pack_typed_cantools": lambda: reference.pack(TYPED),
        "codec_decode_cantools": lambda: reference.decode(frame),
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
    res["plan_decode_speedup"] = res["codec_decode_cantools_us"] / res["codec_decode_us"]
    res["plan_pack_typed_speedup"] = (
        res["codec_pack_typed_cantools_us"] / res["codec_pack_typed_us"]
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
    res.update(_secoc_cases(number, repeat))
    res["secoc_pack_over_plain_pack_ratio"] = (
        res["secoc_pack_typed_us"] / res["codec_pack_typed_us"]
    )
    res["secoc_decode_over_plain_decode_ratio"] = (
        res["secoc_decode_us"] / res["plain_decode_stream_us"]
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
