"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT → a setpoint in the fleet's local frame.

Each flavour reads ``type_mask`` (position, velocity, acceleration, yaw, yaw rate) and the
frame as its autopilot does; the result is in the fleet's local frame (x north, y east,
z up). Pure: no state, no clock. None: the autopilot drops the message (it is no
setpoint and keeps no offboard / guided stream alive).

PX4 (``MavlinkReceiver::handle_message_set_position_target_local_ned`` / ``_global_int``,
src/modules/mavlink/mavlink_receiver.cpp, 1.14+):

- LOCAL_NED (around home): position, velocity and acceleration masked per axis; an
  ignored axis is NaN (not commanded there), and so is a NaN (or infinite) value in a
  used field: it is no rejection.
- BODY_NED: no position; velocity used only when none of its three ignore bits is set,
  then rotated by the current yaw (x forward, y right, z down); acceleration likewise.
- Any other local frame (LOCAL_OFFSET_NED, BODY_OFFSET_NED, ...): "coordinate frame
  unsupported", dropped.
- GLOBAL_INT: the position is used only when none of the x/y/z ignore bits is set, in
  GLOBAL_INT (AMSL), GLOBAL_RELATIVE_ALT_INT or GLOBAL_TERRAIN_ALT_INT (terrain taken as
  flat at home); another frame with the position used is dropped. Velocity and
  acceleration per axis, NED.
- Yaw and yaw rate raw (BODY_NED's too: not rotated). FORCE with an acceleration:
  dropped. No position, velocity or acceleration (all NaN; a yaw alone): "invalid",
  dropped.

ArduCopter (GCS_Mavlink.cpp) takes position, velocity and acceleration all-or-nothing
(any of a field's three bits set ignores it), LOCAL_NED around home, LOCAL_OFFSET_NED,
BODY_NED and BODY_OFFSET_NED around the current position (the body frames rotated by
the current yaw, yaw included) and the GLOBAL* frames (AMSL, relative to home, or
terrain — taken as flat); an unknown frame or NaN in a used field rejects the setpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.autopilot_modes import Flavour
from shared.frames import Vec3
from shared.geodesy import GeoOrigin, geodetic_to_local
from sim.sitl.inbound import SetpointIn

__all__ = ["Setpoint", "alt_to_amsl", "interpret"]

IGNORE_POS = 0x7
IGNORE_VEL = 0x38
IGNORE_ACC = 0x1C0
FORCE = 0x200
IGNORE_YAW = 0x400
IGNORE_YAW_RATE = 0x800

LOCAL_FRAMES = frozenset((1, 7, 8, 9))
GLOBAL_FRAMES = frozenset((0, 3, 5, 6, 10, 11))
RELATIVE_ALT_FRAMES = frozenset((3, 6, 10, 11))
# PX4: the only local frames it takes, and the GLOBAL_INT frames a position may be in.
PX4_LOCAL_NED, PX4_BODY_NED = 1, 8
PX4_GLOBAL_FRAMES = frozenset((5, 6, 11))

_NAN3: Vec3 = (math.nan, math.nan, math.nan)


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


def _finite(v: Vec3) -> bool:
    return all(math.isfinite(c) for c in v)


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
    """The setpoint ``s`` means, given the vehicle's yaw, position and home; None: dropped.

    The rules of each flavour are in the module docstring.
    """
    if flavour is Flavour.PX4:
        return _px4(s, yaw=yaw, home=home, home_amsl=home_amsl, origin=origin)
    return _ardupilot(s, yaw=yaw, pos=pos, home=home, home_amsl=home_amsl, origin=origin)


# ---- PX4 ---------------------------------------------------------------------------------


def _nan_if_not_finite(v: Vec3) -> Vec3 | None:
    """A PX4 trajectory_setpoint field: a non-finite component is not commanded (NaN; PX4's
    controllers test PX4_ISFINITE); all of them NaN: None (the field is unused)."""
    x, y, z = (c if math.isfinite(c) else math.nan for c in v)
    if math.isnan(x) and math.isnan(y) and math.isnan(z):
        return None
    return (x, y, z)


def _px4_axes(vals: Vec3, mask: int, first_bit: int) -> Vec3:
    """PX4's per-axis mask of a NED field: an ignored axis is NaN; → the local frame (z up)."""
    v = _axes(vals, mask, first_bit, True) or _NAN3
    return (v[0], v[1], -v[2])


def _px4_body(vals: Vec3, mask: int, first_bit: int, yaw: float) -> Vec3:
    """PX4's BODY_NED velocity / acceleration: used only if none of its three ignore bits is
    set, then rotated from body (x forward, y right, z down) by the yaw; → local (z up)."""
    if (mask >> first_bit) & 0x7:
        return _NAN3
    n, e = _rotate(vals[0], vals[1], yaw)
    return (n, e, -vals[2])


def _px4(
    s: SetpointIn, *, yaw: float, home: Vec3, home_amsl: float, origin: GeoOrigin
) -> Setpoint | None:
    m = s.type_mask
    vel_ned, acc_ned = (s.vx, s.vy, s.vz), (s.afx, s.afy, s.afz)
    if s.is_global:
        target = _NAN3
        if not m & IGNORE_POS:  # the position, all or nothing
            if s.frame not in PX4_GLOBAL_FRAMES:
                return None  # "SET_POSITION_TARGET_GLOBAL_INT invalid coordinate frame"
            # lat_int / lon_int never are NaN on the wire; alt is a float: NaN stays NaN.
            lat, lon, alt = (c if math.isfinite(c) else math.nan for c in (s.x, s.y, s.z))
            loc = geodetic_to_local(
                origin,
                lat * 1e-7 if lat == lat else origin.lat,
                lon * 1e-7 if lon == lon else origin.lon,
                alt_to_amsl(alt, s.frame, home_amsl) if alt == alt else origin.alt,
            )
            target = (
                float(loc[0]) if lat == lat else math.nan,
                float(loc[1]) if lon == lon else math.nan,
                float(loc[2]) if alt == alt else math.nan,
            )
        vel = _px4_axes(vel_ned, m, 3)
        acc = _px4_axes(acc_ned, m, 6)
    elif s.frame == PX4_LOCAL_NED:
        raw = _px4_axes((s.x, s.y, s.z), m, 0)
        target = (home[0] + raw[0], home[1] + raw[1], home[2] + raw[2])
        vel = _px4_axes(vel_ned, m, 3)
        acc = _px4_axes(acc_ned, m, 6)
    elif s.frame == PX4_BODY_NED:
        target = _NAN3  # PX4 takes no BODY_NED position
        vel = _px4_body(vel_ned, m, 3, yaw)
        # R * acceleration_body_sp: the attitude; the yaw alone near hover.
        acc = _px4_body(acc_ned, m, 6, yaw)
    else:
        return None  # "SET_POSITION_TARGET_LOCAL_NED coordinate frame unsupported"
    p, v, a = _nan_if_not_finite(target), _nan_if_not_finite(vel), _nan_if_not_finite(acc)
    if a is not None and m & FORCE:
        return None  # "force not supported"
    if p is None and v is None and a is None:
        return None  # "invalid, missing position, velocity or acceleration"
    yaw_sp = s.yaw if not m & IGNORE_YAW and math.isfinite(s.yaw) else None
    rate = s.yaw_rate if not m & IGNORE_YAW_RATE and math.isfinite(s.yaw_rate) else None
    return Setpoint(p, v, a, yaw_sp, rate)


# ---- ArduCopter ----------------------------------------------------------------------------


def _ardupilot(
    s: SetpointIn, *, yaw: float, pos: Vec3, home: Vec3, home_amsl: float, origin: GeoOrigin
) -> Setpoint | None:
    """ArduCopter uses position, velocity and acceleration all-or-nothing and rejects NaN in
    a used field; its LOCAL_OFFSET_NED, BODY_NED and BODY_OFFSET_NED positions are offsets
    from the current position (GCS_Mavlink.cpp)."""
    m = s.type_mask
    raw_pos = _axes((s.x, s.y, s.z), m, 0, False)
    target: Vec3 | None = None
    if s.is_global:
        if s.frame not in GLOBAL_FRAMES:
            return None
        rot = 0.0
        if raw_pos is not None:
            if not _finite(raw_pos):
                return None
            lat, lon, alt = raw_pos
            loc = geodetic_to_local(
                origin, lat * 1e-7, lon * 1e-7, alt_to_amsl(alt, s.frame, home_amsl)
            )
            target = (float(loc[0]), float(loc[1]), float(loc[2]))
    else:
        if s.frame not in LOCAL_FRAMES:
            return None
        rot = yaw if s.frame in (8, 9) else 0.0
        if raw_pos is not None:
            if not _finite(raw_pos):
                return None
            n, e = _rotate(raw_pos[0], raw_pos[1], rot)
            bx, by, bz = pos if s.frame in (7, 8, 9) else home
            target = (bx + n, by + e, bz - raw_pos[2])
    vel = acc = None
    raw_vel = _axes((s.vx, s.vy, s.vz), m, 3, False)
    if raw_vel is not None:
        if not _finite(raw_vel):
            return None
        vn, ve = _rotate(raw_vel[0], raw_vel[1], rot)
        vel = (vn, ve, -raw_vel[2])
    raw_acc = _axes((s.afx, s.afy, s.afz), m, 6, False) if not m & FORCE else None
    if raw_acc is not None:
        if not _finite(raw_acc):
            return None
        an, ae = _rotate(raw_acc[0], raw_acc[1], rot)
        acc = (an, ae, -raw_acc[2])
    yaw_sp = s.yaw + rot if not m & IGNORE_YAW and math.isfinite(s.yaw) else None
    rate = s.yaw_rate if not m & IGNORE_YAW_RATE and math.isfinite(s.yaw_rate) else None
    if target is None and vel is None and acc is None and yaw_sp is None and rate is None:
        return None
    return Setpoint(target, vel, acc, yaw_sp, rate)
