"""MAVLink 2 framing without pymavlink's per-packet objects (sans-io).

pymavlink builds a message object and a header object per packet and parses byte by
byte through a generic state machine: ~10 µs per message, which for the few messages
that flow at the control rate (LOCAL_POSITION_NED and SET_POSITION_TARGET_LOCAL_NED
in the agent, the SITL's telemetry) is most of the per-tick cost of the agent and the
simulator. These functions frame and unframe exactly pymavlink's bytes — MAVLink 2,
trailing payload zeros trimmed, CRC-16/MCRF4XX with the message's CRC extra byte, the
caller's sequence number and ids — with one ``struct`` call, and take the message
layout (field order, struct, CRC extra) from pymavlink's own dialect classes, so there
is no second copy of the message definitions. Unsigned frames only: signing, MAVLink 1,
several frames in one datagram or a bad CRC are the caller's cue to use pymavlink.
The agent (``companion.mavframe``) and the SITL (``sim.sitl.fastframe``) both frame
through here.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from shared.mavlink_dialect import mav

__all__ = [
    "MAX_FRAME_LEN",
    "STX_V2",
    "crc16",
    "decode_exact",
    "frame_v2",
    "frames_fit",
    "parse_datagram",
]

_mcrf4xx: Callable[[bytes, int], int] | None
try:
    from fastcrc import crc16 as _fast

    _mcrf4xx = _fast.mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is in constraints.txt
    _mcrf4xx = None

STX_V2 = 0xFD
STX_V1 = 0xFE
MAX_FRAME_LEN = 280
"""The longest MAVLink frame [bytes]: MAVLink 2, 255 bytes of payload, signed."""
_SIGNED = 0x01  # MAVLink 2 incompat_flags: a 13-byte signature follows the CRC
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_EXTRA = [bytes((i,)) for i in range(256)]


def crc16(data: bytes, extra: int) -> int:
    """CRC-16/MCRF4XX of ``data`` then the message's CRC extra byte (MAVLink's X.25)."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(_EXTRA[extra], _mcrf4xx(data, 0xFFFF)))
    c = mav.x25crc(data)
    c.accumulate(_EXTRA[extra])
    return int(c.crc)


def frame_v2(msg_id: int, extra: int, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """One unsigned MAVLink 2 frame, as pymavlink packs it (trailing zeros trimmed)."""
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    head = _HEADER.pack(
        STX_V2, plen, 0, 0, seq & 0xFF, sysid, compid, msg_id & 0xFFFF, msg_id >> 16
    )
    body = head[1:] + payload[:plen]
    return b"\xfd" + body + _CRC.pack(crc16(body, extra))


def decode_exact(data: bytes, cls: Any) -> tuple[int, int, tuple[Any, ...]] | None:
    """(source system, source component, fields in wire order) when ``data`` is exactly
    one unsigned MAVLink 2 frame of pymavlink message class ``cls`` with a good CRC;
    None for anything else."""
    n = len(data)
    msg_id: int = cls.id
    if (
        n < 12
        or data[0] != STX_V2
        or data[2]
        or data[7] != msg_id & 0xFF
        or data[8] != (msg_id >> 8) & 0xFF
        or data[9] != msg_id >> 16
    ):
        return None
    body: struct.Struct = cls.unpacker
    plen = data[1]
    if plen > body.size or n != plen + 12:
        return None
    end = 10 + plen
    if crc16(data[1:end], cls.crc_extra) != data[end] | data[end + 1] << 8:
        return None
    payload = data[10:end]
    if plen < body.size:
        payload += bytes(body.size - plen)
    return data[5], data[6], body.unpack(payload)


def frames_fit(data: bytes) -> bool:
    """Whether ``data`` is whole MAVLink frames back to back, by their headers alone:
    each starts with a start byte and is as long as its header says (MAVLink 1: 8 bytes
    + payload; MAVLink 2: 12 + payload, + 13 when signed), so none exceeds
    :data:`MAX_FRAME_LEN`. A datagram holds whole frames; anything else (a 65 KB
    datagram of noise, a frame cut short, bytes between frames) is refused here, at a
    cost of one step per frame, before pymavlink's parser spends ~0.2 µs a byte on it."""
    n, i = len(data), 0
    if n == 0:
        return False
    while i < n:
        if n - i < 3:
            return False
        stx, plen = data[i], data[i + 1]
        if stx == STX_V2:
            i += 12 + plen + (13 if data[i + 2] & _SIGNED else 0)
        elif stx == STX_V1:
            i += 8 + plen
        else:
            return False
    return i == n


def parse_datagram(codec: Any, data: bytes) -> list[Any]:
    """The messages of one UDP datagram, through pymavlink's parser ``codec``.

    A datagram holds whole frames, so whatever a previous one left half-parsed (garbage
    that began like a frame header and claimed up to 255 bytes) is dropped first: kept,
    it swallowed the next datagram — another client's good frames — into one bad frame.
    For UDP only: a byte stream (TCP, serial) carries frames across reads."""
    if codec.buf_len():
        codec.buf = bytearray()
        codec.buf_index = 0
        codec.expected_length = mav.HEADER_LEN_V1 + 2  # pymavlink's initial state
    return list(codec.parse_buffer(data) or ())
