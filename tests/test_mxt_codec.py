"""MXT codec: hand-written vectors from the layout table, exact round trips, clear errors."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpd.robot import codec
from dmpd.robot.codec import Command, IOType, Joint, Monitor, Packet, Pose, Pulse


def _at(buf: bytearray, offset: int, hex_bytes: str) -> None:
    data = bytes.fromhex(hex_bytes)
    buf[offset : offset + len(data)] = data


def test_sizes() -> None:
    assert codec.PACKET_SIZE == 196
    assert codec.SLOT_OFFSETS == (8, 68, 112, 156)
    assert len(codec.encode(Packet(), reply=False)) == 196


def test_command_vector() -> None:
    # MOVE, SendType POSE, RecvType POSE; x = 100.0 (0x42c80000), y = -2.0, z = 0.5, sflg1 7, sflg2 0x01020304
    expected = bytearray(196)
    _at(expected, 0, "0100 0100 0100 0000")
    _at(expected, 8, "0000c842 000000c0 0000003f")  # x, y, z at 8, 12, 16
    _at(expected, 40, "07000000 04030201")  # sflg1, sflg2 at 40, 44
    _at(expected, 50, "0100 8403 ffff")  # RecvIOType output, BitTop 900, BitMask
    _at(expected, 60, "78563412")  # CCount
    _at(expected, 64, "0400")  # RecvType1 FPOSE
    _at(expected, 108, "0700")  # RecvType2 FB_POSE
    _at(expected, 152, "0200")  # RecvType3 JOINT
    packet = Packet(
        command=Command.MOVE,
        send_type=Monitor.POSE,
        recv_type=Monitor.POSE,
        dat=Pose(100.0, -2.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 7, 0x01020304),
        recv_io_type=IOType.OUTPUT,
        bit_top=900,
        bit_mask=0xFFFF,
        ccount=0x12345678,
        recv_type1=Monitor.FPOSE,
        recv_type2=Monitor.FB_POSE,
        recv_type3=Monitor.JOINT,
    )
    assert codec.encode(packet, reply=False) == bytes(expected)
    assert codec.decode(bytes(expected), reply=False) == packet


def test_reply_vector() -> None:
    expected = bytearray(196)
    _at(expected, 0, "0100 0200 0200")  # MOVE, SendType = RecvType = JOINT
    _at(expected, 8, "0000803f 000000bf")  # j1 = 1.0, j2 = -0.5
    _at(expected, 48, "0100 0000 8403 ffff 0200")  # SendIOType output, BitTop 900, BitMask, IoData 2
    _at(expected, 58, "0300 2a000000")  # TCount 3, CCount 42
    _at(expected, 64, "0400 0000 0000c842")  # RecvType1 FPOSE, dat1.x = 100.0
    _at(expected, 108, "0900 0000 ffffffff")  # RecvType2 FB_PULSE, dat2.p1 = -1
    _at(expected, 140, "ffffff7f")  # dat2.p8 = 2**31 - 1
    _at(expected, 152, "0b00 0000 32000000")  # RecvType3 FBKCUR, dat3.p1 = 50 %
    packet = codec.decode(bytes(expected), reply=True)
    assert packet.command == Command.MOVE and packet.recv_type == Monitor.JOINT
    assert packet.dat == Joint(1.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert (packet.send_io_type, packet.bit_top, packet.bit_mask, packet.io_data) == (1, 900, 0xFFFF, 2)
    assert (packet.tcount, packet.ccount) == (3, 42)
    assert packet.dat1 == Pose(100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0)
    assert packet.dat2 == Pulse(-1, 0, 0, 0, 0, 0, 0, 2**31 - 1)
    assert packet.dat3 == Pulse(50, 0, 0, 0, 0, 0, 0, 0)
    assert codec.encode(packet, reply=True) == bytes(expected)


def test_unused_bytes_encode_as_zeros() -> None:
    packet = Packet(command=Command.MOVE, send_type=Monitor.JOINT, dat=Joint(1, 2, 3, 4, 5, 6, 7, 8))
    dirty = bytearray(b"\xff" * 196)
    codec.encode_into(packet, dirty, reply=False)
    assert bytes(dirty) == codec.encode(packet, reply=False)
    assert bytes(dirty[40:48]) == bytes(8) and bytes(dirty[64:]) == bytes(132)


f32 = st.floats(width=32, allow_nan=False)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
i32 = st.integers(-(2**31), 2**31 - 1)
poses = st.builds(Pose, f32, f32, f32, f32, f32, f32, f32, f32, u32, u32)
joints = st.builds(Joint, *[f32] * 8)
pulses = st.builds(Pulse, *[i32] * 8)


@st.composite
def slots(draw: st.DrawFn) -> tuple[int, codec.Slot]:
    code = draw(st.sampled_from(list(Monitor)))
    view = codec.view_of(code)
    strategy = {Pose: poses, Joint: joints, Pulse: pulses}.get(view)
    return code, (draw(strategy) if strategy is not None else None)


@st.composite
def packets(draw: st.DrawFn, reply: bool) -> Packet:
    (t0, d0), (t1, d1), (t2, d2), (t3, d3) = (draw(slots()) for _ in range(4))
    if not reply:
        d1 = d2 = d3 = None
    scalars = [draw(u16) for _ in range(10)]
    return Packet(
        command=scalars[0],
        send_type=t0 if not reply else draw(u16),
        recv_type=t0 if reply else draw(st.sampled_from(list(Monitor))),
        reserve=scalars[1],
        dat=d0,
        send_io_type=scalars[2],
        recv_io_type=scalars[3],
        bit_top=scalars[4],
        bit_mask=scalars[5],
        io_data=scalars[6],
        tcount=scalars[7],
        ccount=draw(u32),
        recv_type1=t1,
        reserve1=scalars[8],
        dat1=d1,
        recv_type2=t2,
        reserve2=scalars[9],
        dat2=d2,
        recv_type3=t3,
        reserve3=0,
        dat3=d3,
    )


@settings(max_examples=150, deadline=None)
@given(packets(reply=True))
def test_reply_round_trip(packet: Packet) -> None:
    data = codec.encode(packet, reply=True)
    assert len(data) == 196
    assert codec.decode(data, reply=True) == packet
    assert codec.encode(codec.decode(data, reply=True), reply=True) == data


@settings(max_examples=150, deadline=None)
@given(packets(reply=False))
def test_command_round_trip(packet: Packet) -> None:
    data = codec.encode(packet, reply=False)
    assert codec.decode(data, reply=False) == packet


def test_float_fields_are_single_precision() -> None:
    packet = Packet(send_type=Monitor.POSE, dat=Pose(0.1, 0, 0, math.pi, 0, 0))
    decoded = codec.decode(codec.encode(packet, reply=False), reply=False).dat
    assert decoded.x == pytest.approx(0.1, abs=1e-8) and decoded.x != 0.1


@pytest.mark.parametrize("size", [0, 10, 195, 197, 400])
def test_wrong_length_is_refused(size: int) -> None:
    with pytest.raises(codec.CodecError, match="196"):
        codec.decode(bytes(size), reply=True)


def test_unknown_monitor_code_names_the_field() -> None:
    data = bytearray(codec.encode(Packet(), reply=True))
    _at(data, 108, "0c00")  # RecvType2 = 12
    with pytest.raises(codec.CodecError, match="dat2"):
        codec.decode(bytes(data), reply=True)
    with pytest.raises(codec.CodecError, match="recv_type2"):
        codec.decode(bytes(data), reply=False)


@pytest.mark.parametrize(
    ("packet", "field"),
    [
        (Packet(tcount=70000), "tcount"),
        (Packet(ccount=-1), "ccount"),
        (Packet(send_type=Monitor.POSE, dat=Joint(0, 0, 0, 0, 0, 0)), "dat"),
        (Packet(send_type=Monitor.POSE, dat=None), "dat"),
        (Packet(send_type=Monitor.PULSE, dat=Pulse(2**31, 0, 0, 0, 0, 0)), "dat"),
        (Packet(send_type=Monitor.POSE, dat=Pose(1e39, 0, 0, 0, 0, 0)), "dat"),  # beyond float32
        (Packet(recv_type1=Monitor.FPOSE, dat1=Pose(0, 0, 0, 0, 0, 0)), "dat1"),
    ],
)
def test_encode_errors_name_the_field(packet: Packet, field: str) -> None:
    with pytest.raises(codec.CodecError, match=field):
        codec.encode(packet, reply=False)
