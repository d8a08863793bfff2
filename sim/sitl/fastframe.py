"""MAVLink 2 framing by hand for the SITL's per-tick messages (sans-io).

pymavlink builds a message object plus a header object per packet and parses byte by
byte; for the messages every vehicle sends or receives at the control rate that is
most of the simulator's cost per vehicle. :class:`FastMessage` is a
:class:`~sim.sitl.telemetry.WireMessage` whose ``pack`` writes exactly pymavlink's
bytes (MAVLink 2, trailing payload zeros trimmed, CRC-16/MCRF4XX with the message's
CRC extra, the link codec's sequence and ids) with one ``struct`` call, and hands the
job to pymavlink when the link signs or MAVLink 1 is forced. :func:`decode_exact`
unpacks a datagram that is exactly one unsigned MAVLink 2 frame of a given message
with a good CRC; anything else is None (the caller lets pymavlink parse it).
"""

from __future__ import annotations

import inspect
import os
import struct
from collections.abc import Callable
from typing import Any, ClassVar

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["FastMessage", "crc16", "decode_exact", "frame_v2"]

_mcrf4xx: Callable[[bytes, int], int] | None
try:
    from fastcrc import crc16 as _fast

    _mcrf4xx = _fast.mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is in constraints.txt
    _mcrf4xx = None

STX_V2 = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def crc16(data: bytes, extra: int) -> int:
    """CRC-16/MCRF4XX of ``data`` then the message's CRC extra byte (MAVLink's X.25)."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(bytes((extra,)), _mcrf4xx(data, 0xFFFF)))
    c = mav.x25crc(data)
    c.accumulate(bytes((extra,)))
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


class FastMessage:
    """One outgoing message of pymavlink class ``cls`` (scalar fields only), the field
    values given in the class's declared order, as for its constructor."""

    __slots__ = ("args", "cls")

    _orders: ClassVar[dict[type, list[int]]] = {}  # wire order of the declared fields
    _tails: ClassVar[dict[type, tuple[Any, ...]]] = {}  # the fields' defaults

    def __init__(self, cls: type, *args: Any) -> None:
        self.cls = cls
        self.args = args

    def get_type(self) -> str:
        return str(self.cls.msgname)  # type: ignore[attr-defined]

    def get_msgId(self) -> int:  # pymavlink's spelling
        return int(self.cls.id)  # type: ignore[attr-defined]

    def pack(self, mav: object, force_mavlink1: bool = False) -> bytes:
        codec: Any = mav
        cls: Any = self.cls
        if force_mavlink1 or codec.signing.sign_outgoing:
            buf: bytes = cls(*self.args).pack(codec, force_mavlink1=force_mavlink1)
            return buf
        order = self._orders.get(cls)
        if order is None:
            order = self._orders[cls] = [cls.fieldnames.index(n) for n in cls.ordered_fieldnames]
            self._tails[cls] = _defaults(cls)
        a = self.args
        if len(a) < len(order):  # extension fields left to their defaults
            a = a + self._tails[cls][len(a) :]
        payload = cls.unpacker.pack(*[a[i] for i in order])
        return frame_v2(
            cls.id, cls.crc_extra, payload, codec.seq, codec.srcSystem, codec.srcComponent
        )


def _defaults(cls: Any) -> tuple[Any, ...]:
    """Every field's constructor default in declared order (None where it has none)."""
    sig = inspect.signature(cls.__init__)
    return tuple(
        None if (d := sig.parameters[n].default) is inspect.Parameter.empty else d
        for n in cls.fieldnames
    )


def decode_exact(data: bytes, cls: Any) -> tuple[int, int, tuple[Any, ...]] | None:
    """(source system, source component, fields in wire order) when ``data`` is exactly
    one unsigned MAVLink 2 frame of ``cls`` with a good CRC; None for anything else."""
    n = len(data)
    msg_id = cls.id
    if (
        n < 12
        or data[0] != STX_V2
        or data[2]
        or data[7] != msg_id & 0xFF
        or data[8] != (msg_id >> 8) & 0xFF
        or data[9] != msg_id >> 16
    ):
        return None
    body = cls.unpacker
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
