"""MAVLink 2 framing by hand for the SITL's per-tick messages (sans-io).

pymavlink builds a message object plus a header object per packet and parses byte by
byte; for the messages every vehicle sends or receives at the control rate that is
most of the simulator's cost per vehicle. :class:`FastMessage` is a
:class:`~sim.sitl.telemetry.WireMessage` whose ``pack`` writes exactly pymavlink's
bytes (MAVLink 2, trailing payload zeros trimmed, CRC-16/MCRF4XX with the message's
CRC extra, the link codec's sequence and ids) with one ``struct`` call, and hands the
job to pymavlink when the link signs or MAVLink 1 is forced. The framing itself, and
:func:`decode_exact` (a datagram that is exactly one unsigned MAVLink 2 frame of a given
message with a good CRC, else None: the caller lets pymavlink parse it), are
:mod:`shared.mavlink_frame`'s, shared with the agent.
"""

from __future__ import annotations

import inspect
from typing import Any, ClassVar

from shared.mavlink_frame import decode_exact, frame_v2

__all__ = ["FastMessage", "decode_exact"]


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
