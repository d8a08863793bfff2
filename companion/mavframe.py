"""MAVLink 2 framing by hand for the two messages of the agent's control loop.

pymavlink builds a message object and a header object per packet and parses byte by
byte through a generic state machine: ~10 µs for the LOCAL_POSITION_NED that comes in
and the SET_POSITION_TARGET_LOCAL_NED that goes out at the control rate, more than the
rest of the agent's own per-tick work. These two are framed here with one
``struct`` call and the CRC (fastcrc when installed, as pymavlink uses): the bytes are
exactly pymavlink's (MAVLink 2, trailing zeros of the payload trimmed, CRC-16/MCRF4XX
with the message's CRC extra, the link's sequence number), and anything else (another
message, several frames in one datagram, a signed frame, a bad CRC) is left to
pymavlink. Sans-io: bytes in, fields out.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["LocalPosition", "crc16", "decode_local_position", "frame_v2", "pack_setpoint"]

_mcrf4xx: Callable[[bytes, int], int] | None
try:
    from fastcrc import crc16 as _fast

    _mcrf4xx = _fast.mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is in constraints.txt
    _mcrf4xx = None

STX_V2 = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")
_LPN = mav.MAVLink_local_position_ned_message
_LPN_ID = _LPN.id
_LPN_EXTRA = bytes((_LPN.crc_extra,))
_LPN_BODY = _LPN.unpacker
_LPN_LEN = _LPN_BODY.size
_SP = mav.MAVLink_set_position_target_local_ned_message
_SP_ID = _SP.id
_SP_EXTRA = bytes((_SP.crc_extra,))
_SP_BODY = _SP.unpacker  # wire order: time, x y z, vx vy vz, afx afy afz, yaw, yaw rate, ...
_CRC = struct.Struct("<H")

# (time_boot_ms, x, y, z, vx, vy, vz) in LOCAL_POSITION_NED's units [ms, m, m/s], NED
LocalPosition = tuple[int, float, float, float, float, float, float]


def crc16(data: bytes, extra: bytes) -> int:
    """CRC-16/MCRF4XX of ``data`` then the message's CRC extra byte (MAVLink's X.25)."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(extra, _mcrf4xx(data, 0xFFFF)))
    c = mav.x25crc(data)
    c.accumulate(extra)
    return int(c.crc)


def frame_v2(msg_id: int, extra: bytes, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """One unsigned MAVLink 2 frame, as pymavlink packs it (trailing zeros trimmed)."""
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    head = _HEADER.pack(
        STX_V2, plen, 0, 0, seq & 0xFF, sysid, compid, msg_id & 0xFFFF, msg_id >> 16
    )
    body = head[1:] + payload[:plen]
    return b"\xfd" + body + _CRC.pack(crc16(body, extra))


def pack_setpoint(
    seq: int,
    sysid: int,
    compid: int,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    frame: int,
    type_mask: int,
    vel: tuple[float, float, float],
    yaw: float,
) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED with velocity and yaw (position, acceleration and yaw
    rate zero; ``type_mask`` says which are used), NED [m/s], yaw [rad]."""
    payload = _SP_BODY.pack(
        time_boot_ms, 0.0, 0.0, 0.0, vel[0], vel[1], vel[2], 0.0, 0.0, 0.0, yaw, 0.0,
        type_mask, target_system, target_component, frame,
    )  # fmt: skip
    return frame_v2(_SP_ID, _SP_EXTRA, payload, seq, sysid, compid)


def decode_local_position(data: bytes, sysid: int) -> LocalPosition | None:
    """The fields of ``data`` when it is exactly one unsigned MAVLink 2 LOCAL_POSITION_NED
    frame from system ``sysid`` with a good CRC; None for anything else."""
    n = len(data)
    if n < 12 or data[0] != STX_V2 or data[7] != _LPN_ID or data[8] or data[9] or data[2]:
        return None
    plen = data[1]
    if plen > _LPN_LEN or n != plen + 12 or data[5] != sysid:
        return None
    end = 10 + plen
    if crc16(data[1:end], _LPN_EXTRA) != data[end] | data[end + 1] << 8:
        return None
    payload = data[10:end]
    if plen < _LPN_LEN:
        payload += bytes(_LPN_LEN - plen)
    fields: LocalPosition = _LPN_BODY.unpack(payload)
    return fields
