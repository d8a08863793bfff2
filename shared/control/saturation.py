"""Command limits shared by every controller: speed, climb/descent and turn rate.

Written for few array operations per call: the agent runs them for one drone every
control period, where each numpy call's fixed cost, not the arithmetic, is the bill
(hence ``np.count_nonzero`` for "any"/"all" of a mask: a few times cheaper than
``ndarray.any()`` on small arrays, and as fast on a fleet's).
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from shared.control.types import Command
from shared.frames import F64, wrap_angle

__all__ = ["clip_velocity", "to_command"]


class _SpeedLimits(Protocol):
    @property
    def max_speed_xy(self) -> float: ...
    @property
    def max_speed_up(self) -> float: ...
    @property
    def max_speed_down(self) -> float: ...


class _Limits(_SpeedLimits, Protocol):
    @property
    def max_accel(self) -> float: ...


def clip_velocity(vel: F64, lim: _SpeedLimits, out: F64 | None = None) -> F64:
    """Limit local-frame velocities (…, 3): horizontal norm, climb and descent rate.

    Returns a new array, or writes into ``out`` (which may be ``vel`` itself).
    """
    if out is None:
        out = np.array(vel, dtype=np.float64, copy=True)
    elif out is not vel:
        np.copyto(out, vel)
    x, y, z = out[..., 0], out[..., 1], out[..., 2]
    vxy2 = x * x
    vxy2 += y * y
    vmax = lim.max_speed_xy
    if vxy2.max(initial=0.0) > vmax * vmax:  # else every factor below is exactly 1
        k = np.sqrt(vxy2)
        np.maximum(k, 1e-12, out=k)
        np.divide(vmax, k, out=k)
        np.minimum(k, 1.0, out=k)
        x *= k
        y *= k
    np.maximum(z, -lim.max_speed_down, out=z)
    np.minimum(z, lim.max_speed_up, out=z)
    return out


def to_command(
    vel_c: F64,
    chi_prev: F64,
    dt: float,
    lim: _Limits,
    hover_speed: float,
    speed_xy: F64 | None = None,
) -> Command:
    """Express a (clipped) velocity command (N, 3) as (v_c, γ_c, χ_c).

    The course is held at its previous value when the horizontal command is
    too small (< 1 mm/s) to define one (the small horizontal command then points
    along it), and its rate is limited to what max_accel allows at the horizontal
    speed actually flown, ``speed_xy`` (m/s; centripetal a = v·dχ/dt), once that
    is above hover speed. Flying the wanted speed along a course that could not
    turn far enough would run away from the target (and the faster it flies, the
    less it may turn): only the part of the horizontal command along the allowed
    course is kept.
    """
    vel = np.array(vel_c, dtype=np.float64, copy=True)  # the command's own setpoint
    x, y = vel[:, 0], vel[:, 1]
    vxy = x * x
    vxy += y * y
    np.sqrt(vxy, out=vxy)
    chi = np.arctan2(y, x)
    small = vxy < 1e-3
    held = np.count_nonzero(small) > 0
    if held:
        np.copyto(chi, chi_prev, where=small)
    flown = vxy if speed_xy is None else speed_xy
    # |Δχ| > a·dt / flown, for drones flying faster than hover speed: the turn is limited.
    # |wrap(d)| = min(|d|, 2π − |d|) while |d| ≤ 2π (both courses in [−π, π]).
    d = chi - chi_prev
    over = np.abs(d)
    if over.max(initial=0.0) > math.pi:
        over = np.abs(wrap_angle(d)) if over.max() > 2.0 * math.pi else over
        np.minimum(over, 2.0 * math.pi - over, out=over)
    over *= flown
    limited = over > lim.max_accel * dt
    limited &= flown > hover_speed
    if np.count_nonzero(limited):
        i = np.flatnonzero(limited)
        f = flown[i]
        max_step = lim.max_accel * dt / np.maximum(f, 1e-9)
        w = wrap_angle(d[i])
        dchi = np.clip(w, -max_step, max_step)
        chi_lim = wrap_angle(chi_prev[i] + dchi)
        vxy_c = vxy[i] * np.maximum(np.cos(w - dchi), 0.0)
        chi[i] = chi_lim
        x[i] = vxy_c * np.cos(chi_lim)
        y[i] = vxy_c * np.sin(chi_lim)
    if held:
        i = np.flatnonzero(small)  # held: want = 0, never limited
        c = chi_prev[i]
        x[i] = vxy[i] * np.cos(c)
        y[i] = vxy[i] * np.sin(c)
    return Command.from_velocity(vel, chi)
