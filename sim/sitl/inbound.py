"""Typed views of the MAVLink messages a simulated vehicle acts on.

pymavlink's message objects are untyped; :func:`decode` turns the few we handle
into frozen dataclasses so that the vehicle state machine is typed end to end.
Everything else decodes to ``None`` and is ignored (as an autopilot ignores it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from shared.mavlink_dialect import mav
from sim.sitl.fastframe import decode_exact

__all__ = [
    "CommandIn",
    "FtpIn",
    "GcsHeartbeat",
    "Inbound",
    "LedControlIn",
    "MissionIn",
    "ParamIn",
    "PingIn",
    "SetModeIn",
    "SetpointIn",
    "TimesyncIn",
    "decode",
    "decode_setpoint_frame",
]


@dataclass(frozen=True)
class _Header:
    src_system: int
    src_component: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class GcsHeartbeat(_Header):
    mav_type: int


@dataclass(frozen=True)
class CommandIn(_Header):
    """COMMAND_LONG or COMMAND_INT. For COMMAND_INT, x/y (degE7) land in params[4]/[5]."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    confirmation: int
    is_int: bool
    frame: int


@dataclass(frozen=True)
class SetModeIn(_Header):
    base_mode: int
    custom_mode: int


@dataclass(frozen=True)
class SetpointIn(_Header):
    """SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT (global: x, y = lat, lon degE7; z = alt m)."""

    is_global: bool
    frame: int
    type_mask: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    afx: float
    afy: float
    afz: float
    yaw: float
    yaw_rate: float


@dataclass(frozen=True)
class ParamIn(_Header):
    """PARAM_REQUEST_LIST (kind 'list'), PARAM_REQUEST_READ ('read'), PARAM_SET ('set';
    ``param_type`` is its MAV_PARAM_TYPE)."""

    kind: str
    name: str
    index: int
    value: float
    param_type: int = 9


@dataclass(frozen=True)
class MissionIn(_Header):
    """MISSION_REQUEST_LIST ('list'), MISSION_COUNT ('count'), MISSION_CLEAR_ALL ('clear'),
    MISSION_REQUEST_INT / MISSION_REQUEST ('request'), MISSION_ACK ('ack')."""

    kind: str
    mission_type: int
    count: int


@dataclass(frozen=True)
class TimesyncIn(_Header):
    tc1: int
    ts1: int


@dataclass(frozen=True)
class PingIn(_Header):
    time_usec: int
    seq: int


@dataclass(frozen=True)
class LedControlIn(_Header):
    """ArduPilot's LED_CONTROL (ardupilotmega.xml, id 186)."""

    instance: int
    pattern: int
    custom: bytes


@dataclass(frozen=True)
class RequestStreamIn(_Header):
    """The legacy REQUEST_DATA_STREAM (MAVProxy sends it)."""

    stream_id: int
    rate_hz: int
    start: bool


@dataclass(frozen=True)
class FtpIn(_Header):
    """FILE_TRANSFER_PROTOCOL request header (the vehicle has no file system: it NAKs)."""

    seq: int
    session: int
    opcode: int


Inbound = (
    FtpIn
    | GcsHeartbeat
    | CommandIn
    | SetModeIn
    | SetpointIn
    | ParamIn
    | MissionIn
    | TimesyncIn
    | PingIn
    | LedControlIn
    | RequestStreamIn
)


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def _f(v: Any) -> float:
    return float(v)


_To = tuple[int, int, int, int]
"""The header of a targeted message: source system, component; target system, component."""


def _params(p: tuple[Any, ...]) -> tuple[float, float, float, float, float, float, float]:
    a, b, c, d, e, f, g = (float(x) for x in p)
    return a, b, c, d, e, f, g


def _command_long(m: Any, to: _To) -> CommandIn:
    p = _params((m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))
    return CommandIn(*to, int(m.command), p, int(m.confirmation), False, 0)


def _command_int(m: Any, to: _To) -> CommandIn:
    p = _params((m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z))
    return CommandIn(*to, int(m.command), p, 0, True, int(m.frame))


def _setpoint(m: Any, to: _To) -> SetpointIn:
    g = m.get_type().endswith("GLOBAL_INT")
    return SetpointIn(
        *to, g, int(m.coordinate_frame), int(m.type_mask),
        _f(m.lat_int if g else m.x), _f(m.lon_int if g else m.y), _f(m.alt if g else m.z),
        _f(m.vx), _f(m.vy), _f(m.vz), _f(m.afx), _f(m.afy), _f(m.afz),
        _f(m.yaw), _f(m.yaw_rate),
    )  # fmt: skip


def _param_list(m: Any, to: _To) -> ParamIn:
    return ParamIn(*to, "list", "", -1, math.nan)


def _param_read(m: Any, to: _To) -> ParamIn:
    return ParamIn(*to, "read", _name(m.param_id), int(m.param_index), math.nan)


def _param_set(m: Any, to: _To) -> ParamIn:
    return ParamIn(*to, "set", _name(m.param_id), -1, _f(m.param_value), int(m.param_type))


_MISSION_KINDS = {
    "MISSION_REQUEST_LIST": "list",
    "MISSION_COUNT": "count",
    "MISSION_CLEAR_ALL": "clear",
    "MISSION_REQUEST_INT": "request",
    "MISSION_REQUEST": "request",
    "MISSION_ACK": "ack",
}


def _mission(m: Any, to: _To) -> MissionIn:
    count = int(getattr(m, "count", 0))
    mtype = int(getattr(m, "mission_type", 0))
    return MissionIn(*to, _MISSION_KINDS[m.get_type()], mtype, count)


def _ping(m: Any, to: _To) -> PingIn:
    return PingIn(*to, int(m.time_usec), int(m.seq))


def _led_control(m: Any, to: _To) -> LedControlIn:
    n = max(0, min(int(m.custom_len), 24))
    return LedControlIn(*to, int(m.instance), int(m.pattern), bytes(m.custom_bytes[:n]))


def _ftp(m: Any, to: _To) -> FtpIn | None:
    pl = bytes(m.payload)
    if len(pl) < 4:
        return None
    return FtpIn(*to, pl[0] | pl[1] << 8, pl[2], pl[3])


def _request_stream(m: Any, to: _To) -> RequestStreamIn:
    return RequestStreamIn(*to, int(m.req_stream_id), int(m.req_message_rate), bool(m.start_stop))


_TARGETED: dict[str, Callable[[Any, _To], Inbound | None]] = {
    "COMMAND_LONG": _command_long,
    "COMMAND_INT": _command_int,
    "SET_POSITION_TARGET_LOCAL_NED": _setpoint,
    "SET_POSITION_TARGET_GLOBAL_INT": _setpoint,
    "PARAM_REQUEST_LIST": _param_list,
    "PARAM_REQUEST_READ": _param_read,
    "PARAM_SET": _param_set,
    **dict.fromkeys(_MISSION_KINDS, _mission),
    "PING": _ping,
    "LED_CONTROL": _led_control,
    "FILE_TRANSFER_PROTOCOL": _ftp,
    "REQUEST_DATA_STREAM": _request_stream,
}
"""Decoders of the messages that name a target system and component, by type."""


def decode(m: Any) -> Inbound | None:
    """A pymavlink message → typed inbound message, or None when the vehicle ignores it."""
    t = m.get_type()
    s, c = int(m.get_srcSystem()), int(m.get_srcComponent())
    if t == "HEARTBEAT":
        return GcsHeartbeat(s, c, 0, 0, int(m.type))
    if t == "SET_MODE":  # no target component
        return SetModeIn(s, c, m.target_system, 0, int(m.base_mode), int(m.custom_mode))
    if t == "TIMESYNC":  # for everyone
        return TimesyncIn(s, c, 0, 0, int(m.tc1), int(m.ts1))
    targeted = _TARGETED.get(t)
    if targeted is None:
        return None
    return targeted(m, (s, c, m.target_system, m.target_component))


_SP_LOCAL = mav.MAVLink_set_position_target_local_ned_message


def decode_setpoint_frame(data: bytes) -> SetpointIn | None:
    """A datagram that is exactly one unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED
    (the setpoint stream, every tick) straight to :class:`SetpointIn`, as
    :func:`decode` would give it; None for anything else (pymavlink parses that)."""
    got = decode_exact(data, _SP_LOCAL)
    if got is None:
        return None
    s, c, f = got
    # wire order: time, x y z, vx vy vz, afx afy afz, yaw, yaw_rate, mask, target sys/comp, frame
    return SetpointIn(
        s, c, f[13], f[14], False, f[15], f[12], f[1], f[2], f[3], f[4], f[5], f[6],
        f[7], f[8], f[9], f[10], f[11],
    )  # fmt: skip
