"""The two messages of the agent's control loop, framed without pymavlink's objects.

The LOCAL_POSITION_NED that comes in and the SET_POSITION_TARGET_LOCAL_NED that goes
out at the control rate cost ~10 µs each through pymavlink, more than the rest of the
agent's own per-tick work; :mod:`shared.mavlink_frame` frames them as pymavlink's
exact bytes. Anything else (another message, several frames in one datagram, a signed
frame, a bad CRC) is left to pymavlink. Sans-io: bytes in, fields out.
"""

from __future__ import annotations

from shared.mavlink_dialect import mav
from shared.mavlink_frame import decode_exact, frame_v2

__all__ = [
    "POS_VEL_ACC_TYPE_MASK",
    "VELOCITY_TYPE_MASK",
    "VEL_ACC_TYPE_MASK",
    "LocalPosition",
    "decode_local_position",
    "pack_setpoint",
]

# SET_POSITION_TARGET_LOCAL_NED type_mask bits set = fields ignored: position 0x7,
# velocity 0x38, acceleration 0x1C0, yaw 0x400, yaw rate 0x800. Yaw always used (see
# docs/companion.md, yaw policy), yaw rate never. Both back ends send these.
VELOCITY_TYPE_MASK = 0x7 | 0x1C0 | 0x800  # velocity only
VEL_ACC_TYPE_MASK = 0x7 | 0x800  # velocity + acceleration feed-forward
POS_VEL_ACC_TYPE_MASK = 0x800  # position + velocity + acceleration

_LPN = mav.MAVLink_local_position_ned_message
_SP = mav.MAVLink_set_position_target_local_ned_message
_SP_ID = _SP.id
_SP_EXTRA = _SP.crc_extra
_SP_BODY = _SP.unpacker  # wire order: time, x y z, vx vy vz, afx afy afz, yaw, yaw rate, ...

# (time_boot_ms, x, y, z, vx, vy, vz) in LOCAL_POSITION_NED's units [ms, m, m/s], NED
LocalPosition = tuple[int, float, float, float, float, float, float]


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
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    acc: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED with velocity and yaw, and the position and
    acceleration where given (zero otherwise; ``type_mask`` says which fields the
    autopilot uses): NED, position [m], velocity [m/s], acceleration [m/s²], yaw [rad];
    yaw rate zero."""
    payload = _SP_BODY.pack(
        time_boot_ms, pos[0], pos[1], pos[2], vel[0], vel[1], vel[2], acc[0], acc[1], acc[2],
        yaw, 0.0, type_mask, target_system, target_component, frame,
    )  # fmt: skip
    return frame_v2(_SP_ID, _SP_EXTRA, payload, seq, sysid, compid)


def decode_local_position(data: bytes, sysid: int) -> LocalPosition | None:
    """The fields of ``data`` when it is exactly one unsigned MAVLink 2 LOCAL_POSITION_NED
    frame from system ``sysid`` with a good CRC; None for anything else."""
    got = decode_exact(data, _LPN)
    if got is None or got[0] != sysid:
        return None
    fields: LocalPosition = got[2]
    return fields
