"""The autopilot's outer loops as pure functions: position/velocity setpoints → the
velocity setpoint the plant's velocity loop follows, plus yaw and the tilt it implies.

Local frame (x north, y east, z up); metres, m/s, rad. No state, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.frames import Vec3
from sim.sitl.setpoints import Setpoint

__all__ = ["KP_POS", "Limits", "climb", "descend", "goto", "limit", "tilt", "track", "yaw_rate"]

KP_POS = 1.0  # position loop gain [1/s]
ACC_LEAD = 0.35  # acceleration feed-forward through the velocity loop's lag [s]
YAW_RATE_MAX = math.radians(90.0)
G = 9.80665


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


@dataclass(frozen=True)
class Limits:
    """Speed limits [m/s]: climb ``up``, sink ``down`` (both > 0), and an optional
    horizontal cap (MAV_CMD_DO_CHANGE_SPEED) applied on top of each mode's own."""

    up: float
    down: float
    xy_cap: float | None = None


def limit(v: Vec3, xy_max: float, lim: Limits) -> Vec3:
    """Scale the horizontal part to ``xy_max`` (and the cap), clamp the vertical one."""
    if lim.xy_cap is not None:
        xy_max = min(xy_max, lim.xy_cap)
    vx, vy, vz = v
    h = math.hypot(vx, vy)
    if h > xy_max:
        k = xy_max / h
        vx, vy = vx * k, vy * k
    return (vx, vy, _clamp(vz, -lim.down, lim.up))


def goto(pos: Vec3, target: Vec3, xy_max: float, lim: Limits) -> Vec3:
    """P-control towards ``target``, speed-limited."""
    return limit(
        (
            KP_POS * (target[0] - pos[0]),
            KP_POS * (target[1] - pos[1]),
            KP_POS * (target[2] - pos[2]),
        ),
        xy_max,
        lim,
    )


def track(
    pos: Vec3,
    sp: Setpoint,
    xy_vel_max: float,
    xy_pos_max: float,
    lim: Limits,
    acc_lead: float = ACC_LEAD,
) -> Vec3:
    """GUIDED / OFFBOARD: velocity feed-forward + position correction + acceleration lead.

    ``acc_lead`` [s] folds the acceleration into the velocity through the velocity loop's
    lag; 0 where the plant takes the acceleration as a feed-forward of its own.
    A NaN component (PX4: that axis masked out) adds nothing on that axis."""
    vx = vy = vz = 0.0
    if sp.vel is not None:
        a, b, c = sp.vel
        vx, vy, vz = (a if a == a else 0.0), (b if b == b else 0.0), (c if c == c else 0.0)
    if sp.pos is not None:
        a, b, c = sp.pos
        if a == a:  # not NaN
            vx += KP_POS * (a - pos[0])
        if b == b:
            vy += KP_POS * (b - pos[1])
        if c == c:
            vz += KP_POS * (c - pos[2])
    if sp.acc is not None:
        a, b, c = sp.acc
        vx += acc_lead * a if a == a else 0.0
        vy += acc_lead * b if b == b else 0.0
        vz += acc_lead * c if c == c else 0.0
    return limit((vx, vy, vz), xy_vel_max if sp.pos is None else xy_pos_max, lim)


def climb(pos: Vec3, over: Vec3, alt: float, speed: float, xy_max: float, lim: Limits) -> Vec3:
    """Takeoff: climb to ``alt`` at up to ``speed`` (at least 0.3 m/s) above ``over``."""
    vz = _clamp(KP_POS * (alt - pos[2]) + 0.3, 0.3, speed)
    return limit((KP_POS * (over[0] - pos[0]), KP_POS * (over[1] - pos[1]), vz), xy_max, lim)


def descend(pos: Vec3, over: Vec3, sink: float, xy_max: float, lim: Limits) -> Vec3:
    """Land: sink at ``sink`` m/s while holding above ``over``."""
    return limit((KP_POS * (over[0] - pos[0]), KP_POS * (over[1] - pos[1]), -sink), xy_max, lim)


def yaw_rate(yaw: float, sp_yaw: float | None, sp_rate: float | None) -> float:
    """Yaw rate [rad/s] towards a yaw setpoint (or a commanded rate), ±90 °/s."""
    if sp_yaw is not None:
        err = (sp_yaw - yaw + math.pi) % (2 * math.pi) - math.pi
        return _clamp(2.0 * err, -YAW_RATE_MAX, YAW_RATE_MAX)
    if sp_rate is not None:
        return _clamp(sp_rate, -YAW_RATE_MAX, YAW_RATE_MAX)
    return 0.0


def tilt(yaw: float, accel: Vec3) -> tuple[float, float]:
    """(roll, pitch) [rad] a multirotor at ``yaw`` needs for a local acceleration [m/s²]."""
    ax, ay, az = accel
    c, s = math.cos(yaw), math.sin(yaw)
    a_fwd = c * ax + s * ay
    a_right = -s * ax + c * ay
    lift = max(G + az, 1.0)
    pitch = -math.atan2(a_fwd, lift)
    roll = math.atan2(a_right * math.cos(pitch), lift)
    return roll, pitch
