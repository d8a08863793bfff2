"""Command limits shared by every controller: speed, climb/descent and turn rate."""

from __future__ import annotations

import numpy as np

from shared.control.gains import CommandLimits
from shared.control.types import Command
from shared.frames import F64, polar_from_velocity, wrap_angle

__all__ = ["clip_velocity", "to_command"]


def clip_velocity(vel: F64, lim: CommandLimits) -> F64:
    """Limit local-frame velocities (…, 3): horizontal norm, climb and descent rate."""
    out = np.array(vel, dtype=np.float64, copy=True)
    vxy = np.hypot(out[..., 0], out[..., 1])
    k = np.minimum(1.0, lim.max_speed_xy / np.maximum(vxy, 1e-12))
    out[..., 0] *= k
    out[..., 1] *= k
    out[..., 2] = np.clip(out[..., 2], -lim.max_speed_down, lim.max_speed_up)
    return out


def to_command(
    vel_c: F64,
    chi_prev: F64,
    dt: float,
    lim: CommandLimits,
    hover_speed: float,
    speed_xy: F64 | None = None,
) -> Command:
    """Express a (clipped) velocity command as (v_c, γ_c, χ_c).

    The course is held at its previous value when the horizontal command is
    too small to define one, and its rate is limited to what max_accel allows
    at the horizontal speed actually flown, ``speed_xy`` (m/s; centripetal
    a = v·dχ/dt), once that is above hover speed.
    """
    v, gamma, chi = polar_from_velocity(vel_c, chi_hold=chi_prev, min_xy=1e-3)
    vxy = v * np.cos(gamma)
    flown = vxy if speed_xy is None else speed_xy
    max_step = np.where(flown > hover_speed, lim.max_accel * dt / np.maximum(flown, 1e-9), np.inf)
    want = wrap_angle(chi - chi_prev)
    dchi = np.clip(want, -max_step, max_step)
    chi_lim = wrap_angle(chi_prev + dchi)
    # Flying the wanted speed along a course that could not turn far enough would
    # run away from the target (and the faster it flies, the less it may turn):
    # keep only the part of the horizontal command along the allowed course.
    keep = np.maximum(np.cos(want - dchi), 0.0)
    vxy_c = vxy * keep
    vz = v * np.sin(gamma)
    speed = np.hypot(vxy_c, vz)
    gamma_c = np.arctan2(vz, vxy_c)
    return Command(speed=speed, gamma=gamma_c, chi=chi_lim)
