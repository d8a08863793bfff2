"""Typed views of the MAVLink messages a simulated vehicle acts on.

pymavlink's message objects are untyped; :func:`decode` turns the few we handle
into frozen dataclasses so that the vehicle state machine is typed end to end.
Everything else decodes to ``None`` and is ignored (as an autopilot ignores it).
"""

from __future__ import annotations

import math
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


def decode(m: Any) -> Inbound | None:
    """A pymavlink message → typed inbound message, or None when the vehicle ignores it."""
    t = m.get_type()
    s, c = int(m.get_srcSystem()), int(m.get_srcComponent())
    if t == "HEARTBEAT":
        return GcsHeartbeat(s, c, 0, 0, int(m.type))
    if t == "COMMAND_LONG":
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        params = tuple(_f(x) for x in p)
        return CommandIn(
            s,
            c,
            m.target_system,
            m.target_component,
            int(m.command),
            params,  # type: ignore[arg-type]
            int(m.confirmation),
            False,
            0,
        )
    if t == "COMMAND_INT":
        p = (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
        params = tuple(_f(x) for x in p)
        return CommandIn(
            s,
            c,
            m.target_system,
            m.target_component,
            int(m.command),
            params,  # type: ignore[arg-type]
            0,
            True,
            int(m.frame),
        )
    if t == "SET_MODE":
        return SetModeIn(s, c, m.target_system, 0, int(m.base_mode), int(m.custom_mode))
    if t in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
        g = t.endswith("GLOBAL_INT")
        return SetpointIn(
            s,
            c,
            m.target_system,
            m.target_component,
            g,
            int(m.coordinate_frame),
            int(m.type_mask),
            _f(m.lat_int if g else m.x),
            _f(m.lon_int if g else m.y),
            _f(m.alt if g else m.z),
            _f(m.vx),
            _f(m.vy),
            _f(m.vz),
            _f(m.afx),
            _f(m.afy),
            _f(m.afz),
            _f(m.yaw),
            _f(m.yaw_rate),
        )
    if t == "PARAM_REQUEST_LIST":
        return ParamIn(s, c, m.target_system, m.target_component, "list", "", -1, math.nan)
    if t == "PARAM_REQUEST_READ":
        return ParamIn(
            s,
            c,
            m.target_system,
            m.target_component,
            "read",
            _name(m.param_id),
            int(m.param_index),
            math.nan,
        )
    if t == "PARAM_SET":
        return ParamIn(
            s,
            c,
            m.target_system,
            m.target_component,
            "set",
            _name(m.param_id),
            -1,
            _f(m.param_value),
            int(m.param_type),
        )
    mission = {
        "MISSION_REQUEST_LIST": "list",
        "MISSION_COUNT": "count",
        "MISSION_CLEAR_ALL": "clear",
        "MISSION_REQUEST_INT": "request",
        "MISSION_REQUEST": "request",
        "MISSION_ACK": "ack",
    }.get(t)
    if mission is not None:
        count = int(getattr(m, "count", 0))
        mtype = int(getattr(m, "mission_type", 0))
        return MissionIn(s, c, m.target_system, m.target_component, mission, mtype, count)
    if t == "TIMESYNC":
        return TimesyncIn(s, c, 0, 0, int(m.tc1), int(m.ts1))
    if t == "PING":
        return PingIn(s, c, m.target_system, m.target_component, int(m.time_usec), int(m.seq))
    if t == "LED_CONTROL":
        n = max(0, min(int(m.custom_len), 24))
        custom = bytes(m.custom_bytes[:n])
        return LedControlIn(
            s, c, m.target_system, m.target_component, int(m.instance), int(m.pattern), custom
        )
    if t == "FILE_TRANSFER_PROTOCOL":
        pl = bytes(m.payload)
        if len(pl) < 4:
            return None
        seq = pl[0] | pl[1] << 8
        return FtpIn(s, c, m.target_system, m.target_component, seq, pl[2], pl[3])
    if t == "REQUEST_DATA_STREAM":
        return RequestStreamIn(
            s,
            c,
            m.target_system,
            m.target_component,
            int(m.req_stream_id),
            int(m.req_message_rate),
            bool(m.start_stop),
        )
    return None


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
