"""The in-process bus (``ecu.node.localbus``): python-can's ``virtual`` rules, and the bench
on it the same as on ``virtual``; the plant's and the TCU's acceptance filters."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EcuStatus, EngineAir, EngineTorque, ThrottleAirCommand, TorqueRequest
from ecu.bus.message import BusMessage
from ecu.node.localbus import INTERFACE, LocalBus, in_process_interface
from hil.bench import run_bench
from hil.config import load_config
from hil.faults import parse_faults
from hil.nodes import PlantApplication, TcuApplication
from hil.simulation import make_plant


def _frame(arb: int = 0x101, data: bytes = b"\x01\x02\x03\x04\x05\x06\x07\x08") -> BusMessage:
    return BusMessage(arbitration_id=arb, is_extended_id=False, dlc=len(data), data=data)


@pytest.mark.parametrize("cls", [LocalBus, VirtualBus])
def test_local_bus_keeps_the_rules_of_virtual(cls: Any) -> None:
    """What a receiver gets, on both interfaces: its own copy, in order, stamped at sending,
    with the channel and ``is_rx``; the sender hears nothing of its own."""
    a, b, c = (cls(channel=f"rules-{cls.__name__}") for _ in range(3))
    try:
        sent = [_frame(0x100 + i) for i in range(3)]
        before = time.time()
        for m in sent:
            a.send(m)
        assert a.recv(timeout=0.0) is None
        got_b = [b.recv(timeout=0.0) for _ in sent]
        got_c = [c.recv(timeout=0.0) for _ in sent]
        assert b.recv(timeout=0.0) is None and c.recv(timeout=0.0) is None
        for m, x, y in zip(sent, got_b, got_c, strict=True):
            assert x is not None and y is not None
            assert x is not m and y is not x and x.data is not y.data is not m.data
            assert (x.arbitration_id, bytes(x.data), x.dlc) == (
                m.arbitration_id,
                bytes(m.data),
                m.dlc,
            )
            assert type(x) is type(m)
            assert x.is_rx and x.channel == f"rules-{cls.__name__}" and x.timestamp >= before
        got_b[0].data[0] ^= 0xFF  # one receiver's frame is its own
        assert got_c[0].data[0] == sent[0].data[0]
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_local_bus_options_timeouts_and_shutdown() -> None:
    own = LocalBus(channel="opts", receive_own_messages=True, preserve_timestamps=True)
    other = LocalBus(channel="opts")
    try:
        m = _frame()
        m.timestamp = 12.5
        own.send(m)
        mine, theirs = own.recv(timeout=0.0), other.recv(timeout=0.0)
        assert mine is not None and not mine.is_rx and mine.timestamp == 12.5
        assert theirs is not None and theirs.is_rx and theirs.timestamp == 12.5
        t0 = time.perf_counter()
        assert other.recv(timeout=0.05) is None and time.perf_counter() - t0 >= 0.04
        # A frame sent from another thread ends a blocking wait.
        threading.Timer(0.05, lambda: own.send(_frame(0x7))).start()
        late = other.recv(timeout=5.0)
        assert late is not None and late.arbitration_id == 0x7
    finally:
        own.shutdown()
    with pytest.raises(can.CanOperationError):
        own.send(_frame())
    other.shutdown()


def _bench(monkeypatch: pytest.MonkeyPatch, local: bool, log: Path) -> dict[str, Any]:
    """A bench with faults on one in-process interface; its JSON without the timing keys."""
    # What python-can makes of the package's entry point (group "can.interface") at import.
    valid = set(can.util.VALID_INTERFACES) - {INTERFACE}
    if local:
        monkeypatch.setitem(can.interfaces.BACKENDS, INTERFACE, ("ecu.node.localbus", "LocalBus"))
        valid.add(INTERFACE)
    else:
        monkeypatch.delitem(can.interfaces.BACKENDS, INTERFACE, raising=False)
    monkeypatch.setattr(can.util, "VALID_INTERFACES", frozenset(valid))
    assert in_process_interface() == (INTERFACE if local else "virtual")
    faults = parse_faults(["drop:torque@100+8", "corrupt-crc:air@150+5", "duplicate:request:0.05"])
    run = run_bench(load_config(), 300, log, faults=faults, seed=2)
    out = run.report.to_json()
    for key in ("strokes_per_s", "latency", "processes"):
        out.pop(key, None)
    return out


def test_the_bench_is_the_same_on_both_in_process_interfaces(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    on_virtual = _bench(monkeypatch, False, tmp_path / "virtual.blf")
    on_local = _bench(monkeypatch, True, tmp_path / "local.blf")
    assert on_local == on_virtual
    assert on_local["faults"]["detected"]["drop"] > 0
    assert (tmp_path / "virtual.blf").read_bytes() == (tmp_path / "local.blf").read_bytes()


class _CountingCodec(FrameCodec):
    def __init__(self) -> None:
        super().__init__()
        self.decoded: list[int] = []

    def decode(self, msg: can.Message) -> Any:
        self.decoded.append(msg.arbitration_id)
        return super().decode(msg)


def test_a_plant_that_does_not_hear_its_partners_decodes_only_the_commands() -> None:
    cfg = load_config()
    plant, sender = make_plant(cfg), FrameCodec()
    frames = [
        sender.pack(TorqueRequest(5, 100.0)),
        sender.pack(EcuStatus(0, 0.0, 0, 0)),
        sender.pack(ThrottleAirCommand(0, 250.0, 0)),
    ]
    deaf, hearing = _CountingCodec(), _CountingCodec()
    apps = [
        PlantApplication(plant, 250.0, deaf, hears_partners=False),
        PlantApplication(make_plant(cfg), 250.0, hearing),
    ]
    for app in apps:
        for m in frames:
            app.on_message(m)
    assert deaf.decoded == [frames[2].arbitration_id] and len(hearing.decoded) == 3
    assert all(app.commands == {0: 250.0} for app in apps)
    assert apps[0].partners.requests_heard == 0 and apps[1].partners.requests_heard == 1


def test_the_tcu_hears_the_ecus_status_only_before_the_first_event() -> None:
    sender, codec = FrameCodec(), _CountingCodec()
    tcu = TcuApplication(np.full(50, 100.0), 3, 4, codec)
    status = sender.pack(EcuStatus(0, 0.0, 0, 0))
    assert len(tcu.on_message(status).frames) == 7  # a hello: the first requests again
    tcu.on_message(sender.pack(EngineTorque(0, 100.0, 1)))
    tcu.on_message(sender.pack(EngineAir(0, 250.0, 1500.0)))
    n = len(codec.decoded)
    assert tcu.on_message(status).frames == () and len(codec.decoded) == n  # not decoded
