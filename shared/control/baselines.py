"""Baseline controllers for comparison (same interface as the formation law).

``pd``: each drone follows its own planned trajectory with position feedback and
velocity feed-forward, closed by the law at the companion's rate. No neighbours, no
observer.

``position``: what show systems fly today (Skybrush-style): the plan's position,
velocity and acceleration at each step are streamed to the autopilot as a position
target (SET_POSITION_TARGET_LOCAL_NED position + velocity + acceleration) and its own
position controller closes the loop, at its own gains and rate. The command's
velocity is the plan's, clipped, for plants and links that take a velocity alone.
"""

from __future__ import annotations

import numpy as np

from shared.control.gains import CommandLimits, Gains
from shared.control.saturation import clip_velocity, to_command
from shared.control.types import Command, FleetState, NeighbourInputs, Reference
from shared.frames import F64, polar_from_velocity

__all__ = ["PDController", "PositionController"]


class _PlanFollower:
    """A baseline without observer: it follows each drone's own plan, course held by
    :func:`to_command` from the last command's."""

    def __init__(self, n: int, gains: Gains, limits: CommandLimits) -> None:
        self.n = n
        self.g = gains
        self.lim = limits
        self.chi_cmd = np.zeros(n)

    @property
    def estimates(self) -> F64:
        return np.zeros((self.n, 0))

    def reset(self, state: FleetState) -> None:
        self.chi_cmd = polar_from_velocity(state.own_vel)[2]


class PDController(_PlanFollower):
    """V_sp = ṙ_i + kp (r_i − x_i), clipped to the limits."""

    def step(self, state: FleetState, ref: Reference, nb: NeighbourInputs, dt: float) -> Command:
        vel_c = ref.pos - state.pos
        vel_c *= self.g.kp
        vel_c += ref.vel
        clip_velocity(vel_c, self.lim, out=vel_c)
        v = state.own_vel
        speed_xy = v[:, 0] * v[:, 0]
        speed_xy += v[:, 1] * v[:, 1]
        cmd = to_command(
            vel_c, self.chi_cmd, dt, self.lim, self.g.hover_speed, np.sqrt(speed_xy, out=speed_xy)
        )
        self.chi_cmd = cmd.chi
        return cmd


class PositionController(_PlanFollower):
    """Position target r_i, velocity ṙ_i and acceleration r̈_i of the plan, as they are."""

    def step(self, state: FleetState, ref: Reference, nb: NeighbourInputs, dt: float) -> Command:
        vel_c = clip_velocity(ref.vel, self.lim)
        v = state.own_vel
        speed_xy = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
        cmd = to_command(vel_c, self.chi_cmd, dt, self.lim, self.g.hover_speed, speed_xy)
        self.chi_cmd = cmd.chi
        return cmd.with_targets(
            accel=np.array(ref.acc, dtype=np.float64), position=np.array(ref.pos, dtype=np.float64)
        )
