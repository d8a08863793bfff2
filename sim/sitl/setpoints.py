"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT → a setpoint in the fleet's local frame.

Honours ``type_mask`` (position, velocity, acceleration, yaw, yaw rate; any
combination) and the frames the autopilots accept: LOCAL_NED (around home),
LOCAL_OFFSET_NED (around the current position), BODY_NED / BODY_OFFSET_NED
(rotated by the current yaw), and the GLOBAL* frames (AMSL, relative to home, or
terrain — taken as flat). Unknown frames and NaN in a used field reject the
setpoint, as PX4 and ArduPilot do. Pure: no state, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.geodesy import GeoOrigin, geodetic_to_local
from sim.sitl.inbound import SetpointIn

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
    yaw [rad from north], yaw rate [rad/s]. None: not commanded."""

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


def interpret(
    s: SetpointIn, *, yaw: float, pos: Vec3, home: Vec3, home_amsl: float, origin: GeoOrigin
) -> Setpoint | None:
    """The setpoint ``s`` means, given the vehicle's yaw, position and home; None to reject."""
    m = s.type_mask
    target: Vec3 | None = None
    if s.is_global:
        if s.frame not in GLOBAL_FRAMES:
            return None
        rot = 0.0
        if m & IGNORE_POS != IGNORE_POS:
            alt = alt_to_amsl(s.z, s.frame, home_amsl)
            loc = geodetic_to_local(origin, s.x * 1e-7, s.y * 1e-7, alt)
            target = (float(loc[0]), float(loc[1]), float(loc[2]))
    else:
        if s.frame not in LOCAL_FRAMES:
            return None
        rot = yaw if s.frame in (8, 9) else 0.0
        if m & IGNORE_POS != IGNORE_POS:
            n, e = _rotate(s.x, s.y, rot)
            bx, by, bz = pos if s.frame in (7, 9) else home
            target = (bx + n, by + e, bz - s.z)
    vel = acc = None
    if m & IGNORE_VEL != IGNORE_VEL:
        vn, ve = _rotate(s.vx, s.vy, rot)
        vel = (vn, ve, -s.vz)
    if m & IGNORE_ACC != IGNORE_ACC and not m & FORCE:
        an, ae = _rotate(s.afx, s.afy, rot)
        acc = (an, ae, -s.afz)
    yaw_sp = s.yaw + rot if not m & IGNORE_YAW and math.isfinite(s.yaw) else None
    rate = s.yaw_rate if not m & IGNORE_YAW_RATE and math.isfinite(s.yaw_rate) else None
    if target is None and vel is None and acc is None and yaw_sp is None and rate is None:
        return None
    used = [*(target or ()), *(vel or ()), *(acc or ())]
    if not all(math.isfinite(v) for v in used):
        return None
    return Setpoint(target, vel, acc, yaw_sp, rate)
