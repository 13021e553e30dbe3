"""The PC side of an MXT session, without I/O: building NULL/MOVE/END packets and reading replies.

Shared by the UDP driver and the in-process simulator so both speak the same bytes. SI at the API (m, rad),
mm in the packets. Commands are rounded to 0.001 mm: a real controller answers tiny float oscillations of a
held pose with an alarm, and a fixed grid makes a held pose byte-identical from cycle to cycle. A reply whose
poses or joints are not finite is malformed (CodecError): a robot state is either finite or absent.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from . import codec
from .codec import Command, IOType, Monitor, Packet, Pose
from .state import Alarm, RobotError, RobotState

_MM_MAX = float(np.finfo(np.float32).max)
"""Largest magnitude (mm) the packet's float32 holds."""

MONITORS = (Monitor.POSE, Monitor.FPOSE, Monitor.FB_POSE, Monitor.JOINT)
"""Monitor types asked for in dat, dat1, dat2, dat3: command, filtered and encoder pose, joints."""


def position_mm(position: ArrayLike) -> tuple[float, float, float]:
    """x, y, z in mm rounded to 0.001 mm from a position in metres; ValueError naming ``position``."""
    try:
        p = np.asarray(position, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"position: not numbers: {position!r}") from None
    if p.shape != (3,):
        raise ValueError(f"position: needs x, y, z in metres, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"position: not finite: {p.tolist()}")
    if not np.all(np.abs(p) * 1000.0 <= _MM_MAX):
        raise ValueError(f"position: {p.tolist()} m does not fit the packet's float32 in mm")
    return (round(p[0] * 1000.0, 3), round(p[1] * 1000.0, 3), round(p[2] * 1000.0, 3))


def _pose_si(slot: codec.Slot, field: str) -> np.ndarray:
    if not isinstance(slot, Pose):
        raise codec.CodecError(f"{field}: expected a POSE slot, got {type(slot).__name__}")
    pose = np.array([slot.x / 1000.0, slot.y / 1000.0, slot.z / 1000.0, slot.a, slot.b, slot.c])
    if not np.all(np.isfinite(pose)):
        raise codec.CodecError(f"{field}: the pose is not finite: {pose.tolist()}")
    return pose


class MxtSession:
    """Packets of one session and the decoding of replies into :class:`RobotState`.

    ``alarm_bit_top``: first output signal bit carrying the controller's alarm number (read through
    RecvIOType = output each cycle); None reads no signals.
    """

    def __init__(self, alarm_bit_top: int | None = None) -> None:
        if alarm_bit_top is not None and not (
            isinstance(alarm_bit_top, int) and 0 <= alarm_bit_top <= 0xFFFF
        ):
            raise ValueError(f"alarm_bit_top: must be None or a 16-bit signal number, got {alarm_bit_top!r}")
        self.alarm_bit_top = alarm_bit_top
        self.ccount = 0
        self.held: Pose | None = None
        self._buf = bytearray(codec.PACKET_SIZE)
        self._packet = Packet(
            recv_type=MONITORS[0],
            recv_type1=MONITORS[1],
            recv_type2=MONITORS[2],
            recv_type3=MONITORS[3],
        )
        if alarm_bit_top is not None:
            self._packet.recv_io_type = IOType.OUTPUT
            self._packet.bit_top = alarm_bit_top
            self._packet.bit_mask = 0xFFFF

    def _encode(self, command: int, pose: Pose | None) -> bytes:
        p = self._packet
        self.ccount = (self.ccount + 1) & 0xFFFFFFFF
        p.command = command
        p.send_type = Monitor.POSE if pose is not None else Monitor.NONE
        p.dat = pose
        p.ccount = self.ccount
        codec.encode_into(p, self._buf, reply=False)
        return bytes(self._buf)

    def null(self) -> bytes:
        """NULL with the monitor types wanted (opens the session)."""
        return self._encode(Command.NULL, None)

    def move(self, position: ArrayLike) -> bytes:
        """MOVE to an absolute position (m); a, b, c, additional axes and structural flags held from open."""
        if self.held is None:
            raise RobotError("send: the session is not open (call open() first)")
        x, y, z = position_mm(position)
        return self._encode(Command.MOVE, self.held._replace(x=x, y=y, z=z))

    def end(self) -> bytes:
        """END (releases the controller's Mxt)."""
        return self._encode(Command.END, None)

    def parse(self, data: bytes | bytearray | memoryview) -> RobotState:
        """The state in a reply; CodecError if the datagram is not a well-formed reply to our monitors."""
        r = codec.decode(data, reply=True)
        joints = r.dat3
        if not isinstance(joints, codec.Joint):
            raise codec.CodecError(f"dat3: expected a JOINT slot, got {type(joints).__name__}")
        q = np.array(joints[:6], dtype=float)
        if not np.all(np.isfinite(q)):
            raise codec.CodecError(f"dat3: the joints are not finite: {q.tolist()}")
        alarm = None
        # the reply echoes BitTop with the signals' value; SendIOType is not relied on (firmware may leave 0).
        if self.alarm_bit_top is not None and r.bit_top == self.alarm_bit_top and r.io_data:
            alarm = Alarm.from_number(r.io_data)
        return RobotState(
            pose=_pose_si(r.dat, "dat"),
            filtered_pose=_pose_si(r.dat1, "dat1"),
            feedback_pose=_pose_si(r.dat2, "dat2"),
            joints=q,
            tcount=r.tcount,
            ccount=r.ccount,
            alarm=alarm,
            io_word=r.io_data,
            datagram=bytes(data),  # (no copy of a bytes object; the driver's receive buffer is reused)
        )

    def hold_from(self, data: bytes | bytearray | memoryview) -> RobotState:
        """Parse the reply to NULL and hold its orientation, additional axes and structural flags."""
        state = self.parse(data)
        pose = codec.decode(data, reply=True).dat
        assert isinstance(pose, Pose)
        if not all(math.isfinite(v) for v in pose[:8]):
            raise RobotError(f"open: the controller reported a non-finite pose {tuple(pose)}")
        self.held = pose
        return state
