"""Neighbour-state packets: a sans-io, versioned, authenticated binary codec.

Wire format (little endian, 64 bytes)::

    offset size field
         0    3 magic  b"SKN"
         3    1 version (2)
         4    2 sysid   (uint16)
         6    2 flags   (uint16, :class:`StateFlags`)
         8    4 show id (uint32)
        12    4 sequence (uint32, per sender, increasing)
        16    8 run start (float64, the show's start time, UTC [s since the epoch])
        24    8 timestamp (float64, show time [s] of the state)
        32   12 position (3 × float32, local frame x north, y east, z up [m])
        44   12 velocity (3 × float32, same frame [m/s])
        56    8 tag: HMAC-SHA256(key, bytes 0..55) truncated to 8 bytes

The run start binds a packet to one run of a show: the key and the show id are the
same every time a show is flown (standalone, the key is derived from the show text),
so without it a packet captured in an earlier run was authentic in the next one, and
its later show time passed for a neighbour's restarted sequence. Version 1 (56 bytes,
no run start) is refused.

:func:`decode` never raises on bad input: it returns a :class:`Rejected` reason.
:class:`ReplayWindow` accepts each (sysid, sequence) at most once and refuses
anything older than its window (RFC 4303-style bitmap).
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
import struct
from dataclasses import dataclass

__all__ = [
    "MAGIC",
    "PACKET_SIZE",
    "RUN_TOLERANCE_S",
    "VERSION",
    "NeighbourPacket",
    "Rejected",
    "ReplayWindow",
    "StateFlags",
    "decode",
    "encode",
    "encode_state",
]

MAGIC = b"SKN"
VERSION = 2
TAG_SIZE = 8
_BODY = struct.Struct("<3sBHHIIdd6f")
# How far apart two drones' run starts [s] may be and still be one run: a GCS start is
# one UTC time for all; standalone agents given the same ``--start-at +SECONDS`` from
# one script compute it each on their own, a few hundred ms apart. Two runs of a show
# are at least a take-off apart, far more than this.
RUN_TOLERANCE_S = 1.0
PACKET_SIZE = _BODY.size + TAG_SIZE


class StateFlags(enum.IntFlag):
    """What the sender is doing; receivers use only AIRBORNE and IN_SHOW."""

    NONE = 0
    ARMED = 1
    AIRBORNE = 2
    IN_SHOW = 4
    HOLDING = 8
    LANDING = 16
    FAILSAFE = 32


@dataclass(frozen=True)
class NeighbourPacket:
    """One neighbour's state at show time ``t`` [s] of the run started at ``start`` (UTC [s])."""

    sysid: int
    show_id: int
    seq: int
    t: float
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    flags: StateFlags = StateFlags.NONE
    start: float = 0.0


class Rejected(enum.Enum):
    """Why a datagram was ignored (the receiver counts each reason)."""

    SIZE = "size"
    MAGIC = "magic"
    VERSION = "version"
    TAG = "tag"
    SHOW = "foreign show"
    RUN = "another run"
    VALUE = "non-finite value"
    REPLAY = "replayed or too old"


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.digest(key, body, _SHA256)[:TAG_SIZE]  # one-shot C HMAC


_SHA256 = hashlib.sha256
_BODY_SIZE = _BODY.size
_FLAGS = [StateFlags(i) for i in range(64)]  # decoded flags (an IntFlag call per packet is slow)
_isfinite = math.isfinite


def encode(p: NeighbourPacket, key: bytes) -> bytes:
    """The 64-byte datagram for ``p`` under ``key``."""
    return encode_state(
        p.sysid, p.show_id, p.seq, p.t, p.pos, p.vel, int(p.flags), key, start=p.start
    )


def encode_state(
    sysid: int,
    show_id: int,
    seq: int,
    t: float,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    flags: int,
    key: bytes,
    start: float = 0.0,
) -> bytes:
    """:func:`encode` from the fields (no packet object: a sender's hot path);
    ``start`` is the run's start time, UTC [s]."""
    body = _BODY.pack(
        MAGIC,
        VERSION,
        sysid & 0xFFFF,
        int(flags) & 0xFFFF,
        show_id & 0xFFFFFFFF,
        seq & 0xFFFFFFFF,
        start,
        t,
        *pos,
        *vel,
    )
    return body + _tag(key, body)


def decode(
    data: bytes, key: bytes, show_id: int, start: float | None = None
) -> NeighbourPacket | Rejected:
    """Check and unpack one datagram; never raises.

    ``start``: this run's start time, UTC [s]; a packet whose run started more than
    :data:`RUN_TOLERANCE_S` away from it is :attr:`Rejected.RUN` (None: any run)."""
    if len(data) != PACKET_SIZE:
        return Rejected.SIZE
    body = data[:_BODY_SIZE]
    if body[:3] != MAGIC:
        return Rejected.MAGIC
    if body[3] != VERSION:
        return Rejected.VERSION
    if not hmac.compare_digest(data[_BODY_SIZE:], _tag(key, body)):
        return Rejected.TAG
    _, _, sysid, flags, sid, seq, run, t, px, py, pz, vx, vy, vz = _BODY.unpack(body)
    if sid != show_id:
        return Rejected.SHOW
    f = _isfinite
    if not (f(run) and f(t) and f(px) and f(py) and f(pz) and f(vx) and f(vy) and f(vz)):
        return Rejected.VALUE
    if start is not None and not abs(run - start) <= RUN_TOLERANCE_S:
        return Rejected.RUN
    return NeighbourPacket(
        sysid, sid, seq, t, (px, py, pz), (vx, vy, vz), _FLAGS[flags & 0x3F], run
    )


class ReplayWindow:
    """Per-sender sequence window: each sequence accepted once, none older than ``size``."""

    def __init__(self, size: int = 64) -> None:
        if size < 1:
            raise ValueError("the replay window needs at least one slot")
        self.size = size
        self._top: dict[int, int] = {}
        self._seen: dict[int, int] = {}  # bit k set: sequence top - k already accepted

    def check(self, sysid: int, seq: int) -> bool:
        """True (and remembered) when (sysid, seq) is new and inside the window."""
        top = self._top.get(sysid)
        if top is None:
            self._top[sysid] = seq
            self._seen[sysid] = 1
            return True
        if seq > top:
            shift = seq - top
            bits = (self._seen[sysid] << shift) | 1 if shift < self.size else 1
            self._seen[sysid] = bits & ((1 << self.size) - 1)
            self._top[sysid] = seq
            return True
        back = top - seq
        if back >= self.size:
            return False
        bit = 1 << back
        if self._seen[sysid] & bit:
            return False
        self._seen[sysid] |= bit
        return True

    def forget(self, sysid: int) -> None:
        """Drop a sender's history (its agent restarted: sequence from 1 again)."""
        self._top.pop(sysid, None)
        self._seen.pop(sysid, None)
