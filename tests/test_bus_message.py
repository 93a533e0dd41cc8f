"""``BusMessage``: a ``can.Message`` whose copies are python-can's, only faster.

The oracle is python-can's own ``Message.__copy__``/``__deepcopy__`` applied to the same
frame; the virtual bus (which copies a frame for every receiver) must deliver what it
delivers for a plain ``can.Message``; every frame the codec makes is one.
"""

from __future__ import annotations

import copy
import pickle

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EcuStatus, EngineTorque, ThrottleAirCommand
from ecu.bus.message import BusMessage
from ecu.bus.secoc import SecOCKeys, SecOCSettings

FIELDS = [s for s in can.Message.__slots__ if s != "__weakref__"]


def _fields(m: can.Message) -> dict[str, object]:
    return {f: getattr(m, f) for f in FIELDS}


messages = st.builds(
    BusMessage,
    timestamp=st.floats(0, 2e9, allow_nan=False),
    arbitration_id=st.integers(0, 0x1FFFFFFF),
    is_extended_id=st.booleans(),
    is_remote_frame=st.booleans(),
    is_error_frame=st.booleans(),
    dlc=st.one_of(st.none(), st.integers(0, 64)),
    channel=st.one_of(
        st.none(), st.text(max_size=8), st.integers(0, 9), st.builds(lambda: ["a", 1])
    ),
    data=st.one_of(st.none(), st.binary(max_size=64), st.lists(st.integers(0, 255), max_size=8)),
    is_fd=st.booleans(),
    is_rx=st.booleans(),
    bitrate_switch=st.booleans(),
    error_state_indicator=st.booleans(),
)


@settings(max_examples=400, deadline=None)
@given(messages)
def test_deepcopy_equals_python_cans(msg: BusMessage) -> None:
    ours = copy.deepcopy(msg)
    theirs = can.Message.__deepcopy__(msg, {})
    assert type(ours) is BusMessage
    assert _fields(ours) == _fields(theirs)
    assert {f: type(v) for f, v in _fields(ours).items()} == {
        f: type(v) for f, v in _fields(theirs).items()
    }
    assert ours.data is not msg.data  # its own payload
    assert (ours.channel is msg.channel) == (theirs.channel is msg.channel)  # a list: copied
    shallow, plain = copy.copy(msg), can.Message.__copy__(msg)
    assert type(shallow) is BusMessage and _fields(shallow) == _fields(plain)
    assert (shallow.data is msg.data) == (plain.data is msg.data)  # the payload shared


class _Payload(bytearray):
    """A payload of a bytearray subclass (python-can's copies keep the class)."""


@pytest.mark.parametrize(
    "data", [None, b"\x01\x02", [3, 4], bytearray(b"\x05"), _Payload(b"\x06\x07")]
)
@pytest.mark.parametrize("remote", [False, True])
@pytest.mark.parametrize("dlc", [None, 2])
def test_copies_of_fields_set_afterwards(data: object, remote: bool, dlc: int | None) -> None:
    """A payload and a dlc assigned after construction (python-can rebuilds them in the
    copy: no payload for a remote frame, a bytearray otherwise, of the payload's class if
    it is one; a missing dlc the payload's length)."""
    msg = BusMessage(arbitration_id=0x10, is_remote_frame=remote)
    msg.data = data  # type: ignore[assignment]
    msg.dlc = dlc  # type: ignore[assignment]
    for ours, theirs in (
        (copy.deepcopy(msg), can.Message.__deepcopy__(msg, {})),
        (copy.copy(msg), can.Message.__copy__(msg)),
    ):
        assert _fields(ours) == _fields(theirs)
        assert type(ours.data) is type(theirs.data)


def test_deepcopy_inside_a_larger_copy_shares_what_python_cans_shares() -> None:
    for kind in (BusMessage, can.Message):
        msg = kind(arbitration_id=0x10, data=b"\x01\x02")
        twin = kind(arbitration_id=0x11)
        twin.data = msg.data  # two frames on one payload
        a, b, data = copy.deepcopy([msg, twin, msg.data])
        assert a.data is b.data is data and data is not msg.data, kind
    with pytest.raises(TypeError):  # a payload python-can cannot copy: neither can we
        view = BusMessage(arbitration_id=1)
        view.data = memoryview(b"\x01")  # type: ignore[assignment]
        copy.deepcopy(view)


def test_copy_is_independent_and_equal() -> None:
    msg = BusMessage(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False)
    dup = copy.deepcopy(msg)
    dup.data[0] = 0xFF
    assert msg.data == bytearray(b"\x01\x02\x03")
    assert msg.equals(copy.deepcopy(msg))
    assert msg.equals(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False))
    assert str(msg) == str(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03",
                                       is_extended_id=False))  # fmt: skip
    back = pickle.loads(pickle.dumps(msg))
    assert type(back) is BusMessage and back.equals(msg)


@pytest.mark.parametrize("kind", [can.Message, BusMessage])
def test_virtual_bus_delivers_the_same(kind: type[can.Message]) -> None:
    """Each receiver gets its own copy, stamped as python-can stamps it."""
    channel = f"bus-message-{kind.__name__}"
    with (
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as tx,
        can.Bus(interface="virtual", channel=channel) as rx1,
        can.Bus(interface="virtual", channel=channel) as rx2,
    ):
        sent = kind(timestamp=12.5, arbitration_id=0x1A0, data=b"\xaa\xbb", is_extended_id=False,
                    is_rx=False)  # fmt: skip
        tx.send(sent)
        got = [rx1.recv(1.0), rx2.recv(1.0)]
    assert all(type(g) is kind for g in got)
    a, b = got
    assert a is not None and b is not None
    assert a.data is not b.data and a.data is not sent.data
    for g in got:
        assert g.timestamp == 12.5 and g.channel == channel and g.is_rx
        assert (g.arbitration_id, bytes(g.data), g.dlc) == (0x1A0, b"\xaa\xbb", 2)
    assert not sent.is_rx and sent.channel is None  # the sender's object is untouched


def test_codec_makes_bus_messages() -> None:
    """Every way the codec makes a frame: the generated packer, the general encoder (with a
    counter given), the typed pack with a counter, and a SecOC-secured frame."""
    codec = FrameCodec()
    secured = FrameCodec(secoc=SecOCSettings(SecOCKeys(default=bytes(range(16)))))
    for frame in (
        ThrottleAirCommand(target_stroke=3, air_mg=120.0, mode=1),
        EcuStatus(stroke=3, disturbance_mg=0.5, fault_flags=0, mode=1),
        EngineTorque(stroke=3, torque_nm=42.0, cylinder=1),
    ):
        for msg in (codec.pack(frame), codec.pack(frame, counter=2), secured.pack(frame)):
            assert type(msg) is BusMessage
        msg = codec.pack(frame)
        assert codec.decode(copy.deepcopy(msg)).value == codec.decode(msg).value
    signals = {"TargetStroke": 3, "AirMassCommand": 120.0, "Mode": 1}
    assert type(codec.encode(ThrottleAirCommand.NAME, signals, counter=1)) is BusMessage
    assert secured.pack(ThrottleAirCommand(3, 120.0, 1)).is_fd
