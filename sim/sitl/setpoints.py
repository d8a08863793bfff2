"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT → a setpoint in the fleet's local frame.

Honours ``type_mask`` (position, velocity, acceleration, yaw, yaw rate; any
combination; per axis on PX4, per field on ArduCopter) and the frames the autopilots
accept: LOCAL_NED (around home), LOCAL_OFFSET_NED (around the current position),
BODY_NED / BODY_OFFSET_NED (rotated by the current yaw; ArduCopter takes both around
the current position, PX4 BODY_NED around home), and the GLOBAL* frames (AMSL, relative to home, or
terrain — taken as flat). Unknown frames and NaN in a used field reject the
setpoint, as PX4 and ArduPilot do. Pure: no state, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.geodesy import GeoOrigin, geodetic_to_local
from sim.sitl.inbound import SetpointIn
from sim.sitl.modes import Flavour

__all__ = ["Setpoint", "Vec3", "alt_to_amsl", "interpret"]

Vec3 = tuple[float, float, float]

IGNORE_POS = 0x7
IGNORE_VEL = 0x38
IGNORE_ACC = 0x1C0
FORCE = 0x200
IGNORE_YAW = 0x400
IGNORE_YAW_RATE = 0x800

LOCAL_FRAMES = frozenset((1, 7, 8, 9))
GLOBAL_FRAMES = frozenset((0, 3, 5, 6, 10, 11))
RELATIVE_ALT_FRAMES = frozenset((3, 6, 10, 11))


@dataclass(frozen=True)
class Setpoint:
    """Local frame (x north, y east, z up): position [m], velocity [m/s], accel [m/s²];
    yaw [rad from north], yaw rate [rad/s]. None: not commanded; a NaN component: not
    commanded on that axis (PX4's per-axis type_mask)."""

    pos: Vec3 | None = None
    vel: Vec3 | None = None
    acc: Vec3 | None = None
    yaw: float | None = None
    yaw_rate: float | None = None


def alt_to_amsl(alt: float, frame: int, home_amsl: float) -> float:
    """An altitude in a MAV_FRAME → metres AMSL."""
    return home_amsl + alt if frame in RELATIVE_ALT_FRAMES else alt


def _rotate(n: float, e: float, yaw: float) -> tuple[float, float]:
    if yaw == 0.0:
        return n, e
    c, s = math.cos(yaw), math.sin(yaw)
    return c * n - s * e, s * n + c * e


def _axes(vals: Vec3, mask: int, first_bit: int, per_axis: bool) -> Vec3 | None:
    """The used components of one field (position, velocity or acceleration) of a setpoint.

    ArduCopter takes a field all-or-nothing: any of its three bits set ignores it
    (``pos_ignore = type_mask & POS_IGNORE``). PX4 masks each axis; an ignored one is NaN
    here (no target on that axis). None: the field is unused.
    """
    bits = (mask >> first_bit) & 0x7
    if bits == 0x7 or (bits and not per_axis):
        return None
    if bits == 0:
        return vals
    x, y, z = (math.nan if bits & (1 << k) else vals[k] for k in range(3))
    return (x, y, z)


def _used_finite(v: Vec3 | None, mask: int, first_bit: int, per_axis: bool) -> bool:
    """Whether the components ``v`` takes from the message are finite (ignored axes are NaN)."""
    if v is None:
        return True
    bits = (mask >> first_bit) & 0x7 if per_axis else 0
    return all(math.isfinite(c) for k, c in enumerate(v) if not bits & (1 << k))


def interpret(
    s: SetpointIn,
    *,
    yaw: float,
    pos: Vec3,
    home: Vec3,
    home_amsl: float,
    origin: GeoOrigin,
    flavour: Flavour,
) -> Setpoint | None:
    """The setpoint ``s`` means, given the vehicle's yaw, position and home; None to reject.

    PX4 masks per axis (an ignored axis is NaN in the result: not commanded there) and
    checks only the used fields for NaN; ArduCopter uses position, velocity and
    acceleration all-or-nothing. ArduCopter's LOCAL_OFFSET_NED, BODY_NED and
    BODY_OFFSET_NED positions are offsets from the current position (GCS_Mavlink.cpp).
    """
    m = s.type_mask
    px4 = flavour is Flavour.PX4
    raw_pos = _axes((s.x, s.y, s.z), m, 0, px4)
    target: Vec3 | None = None
    if s.is_global:
        if s.frame not in GLOBAL_FRAMES:
            return None
        rot = 0.0
        if raw_pos is not None:
            if not _used_finite(raw_pos, m, 0, px4):
                return None
            lat, lon, alt = raw_pos
            # One geodetic conversion; an ignored axis stays NaN in the local frame.
            loc = geodetic_to_local(
                origin,
                lat * 1e-7 if math.isfinite(lat) else origin.lat,
                lon * 1e-7 if math.isfinite(lon) else origin.lon,
                alt_to_amsl(alt, s.frame, home_amsl) if math.isfinite(alt) else origin.alt,
            )
            target = (
                float(loc[0]) if math.isfinite(lat) else math.nan,
                float(loc[1]) if math.isfinite(lon) else math.nan,
                float(loc[2]) if math.isfinite(alt) else math.nan,
            )
    else:
        if s.frame not in LOCAL_FRAMES:
            return None
        rot = yaw if s.frame in (8, 9) else 0.0
        if raw_pos is not None:
            if not _used_finite(raw_pos, m, 0, px4):
                return None
            n, e = _rotate(raw_pos[0], raw_pos[1], rot)
            offset = (7, 9) if px4 else (7, 8, 9)
            bx, by, bz = pos if s.frame in offset else home
            target = (bx + n, by + e, bz - raw_pos[2])
    vel = acc = None
    raw_vel = _axes((s.vx, s.vy, s.vz), m, 3, px4)
    if raw_vel is not None:
        if not _used_finite(raw_vel, m, 3, px4):
            return None
        vn, ve = _rotate(raw_vel[0], raw_vel[1], rot)
        vel = (vn, ve, -raw_vel[2])
    raw_acc = _axes((s.afx, s.afy, s.afz), m, 6, px4) if not m & FORCE else None
    if raw_acc is not None:
        if not _used_finite(raw_acc, m, 6, px4):
            return None
        an, ae = _rotate(raw_acc[0], raw_acc[1], rot)
        acc = (an, ae, -raw_acc[2])
    yaw_sp = s.yaw + rot if not m & IGNORE_YAW and math.isfinite(s.yaw) else None
    rate = s.yaw_rate if not m & IGNORE_YAW_RATE and math.isfinite(s.yaw_rate) else None
    if target is None and vel is None and acc is None and yaw_sp is None and rate is None:
        return None
    return Setpoint(target, vel, acc, yaw_sp, rate)
