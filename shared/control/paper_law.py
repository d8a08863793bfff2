"""The design paper's SMDO + DSC, literally (``paper`` variant, for comparison only).

Per-axis step 1 with the paper's divisions: α_v = num_x / (d·cosγ·cosχ),
sin χ_d = num_y / (d·v·cosγ), sin γ_d = num_z / (d·v); the DSC filters reuse
the actuator constant τ_v; step 2 per channel as in §5; six observer channels
(x, y, z, v, γ, χ) with the angle channels wrapped and frozen below hover speed.
The singular denominators are only kept away from zero (sign preserved), so
this variant degrades exactly where the paper's law does (χ near ±90°, hover).
"""

from __future__ import annotations

import numpy as np

from shared.control.dsc import desired_velocity
from shared.control.gains import CommandLimits, Gains
from shared.control.saturation import clip_velocity, to_command
from shared.control.smdo import SuperTwistingObserver
from shared.control.types import Command, FleetState, NeighbourInputs, Reference
from shared.frames import F64, polar_from_velocity, velocity_from_polar, wrap_angle

__all__ = ["PaperController"]

_EPS = 1e-3


def _away_from_zero(x: F64, eps: float) -> F64:
    return np.where(np.abs(x) < eps, np.where(x < 0, -eps, eps), x)


class PaperController:
    """The paper's per-axis law; same interface as :class:`FormationController`."""

    def __init__(self, n: int, gains: Gains, limits: CommandLimits) -> None:
        self.n = n
        self.g = gains
        self.lim = limits
        l1p, l2p = gains.lambda_pos
        l1v, l2v = gains.lambda_vel
        self.obs = SuperTwistingObserver(
            n,
            np.array([l1p, l1p, l1p, l1v, l1v, l1v]),
            np.array([l2p, l2p, l2p, l2v, l2v, l2v]),
            fn=gains.observer,
            boundary=gains.boundary,
            angle=np.array([False, False, False, False, True, True]),
        )
        self.bar = np.zeros((n, 3))  # filtered (v_d, γ_d, χ_d)
        self.cmd = np.zeros((n, 3))
        self._chi = np.zeros(n)
        self._started = False

    @property
    def estimates(self) -> F64:
        return self.obs.estimate

    def _polar(self, vel: F64) -> F64:
        v, gamma, chi = polar_from_velocity(vel, chi_hold=self._chi, min_xy=1e-3)
        self._chi = chi
        return np.column_stack((v, gamma, chi))

    def reset(self, state: FleetState) -> None:
        s = self._polar(state.own_vel)
        self.obs.reset(np.column_stack((state.pos, s)))
        self.bar = s.copy()
        self.cmd = s.copy()
        self._started = True

    def step(self, state: FleetState, ref: Reference, nb: NeighbourInputs, dt: float) -> Command:
        if not self._started:
            self.reset(state)
        g = self.g
        s = self._polar(state.own_vel)
        v, gamma, chi = s[:, 0], s[:, 1], s[:, 2]
        taus = np.array([g.tau_v, g.tau_gamma, g.tau_chi])
        slow = v < g.hover_speed
        frozen = np.zeros((self.n, 6), dtype=bool)
        frozen[:, 4] = slow
        frozen[:, 5] = slow
        if state.on_ground is not None:
            frozen |= state.on_ground[:, None]
        w = self.obs.correct(np.column_stack((state.pos, s)), dt, frozen)
        # num = Σ a_ij(ẋ_j + ṗ_ij) + b ṙ_i - k1 e - (d + b) ω̂ ; desired_velocity gives num/(d+b).
        u = desired_velocity(state, ref, nb, g.k1)
        u = u - w[:, :3]
        vv = np.maximum(v, g.hover_speed)
        cg = np.cos(gamma)
        alpha_v = u[:, 0] / _away_from_zero(cg * np.cos(chi), _EPS)
        alpha_chi = np.arcsin(np.clip(u[:, 1] / (vv * _away_from_zero(cg, _EPS)), -1, 1))
        alpha_gamma = np.arcsin(np.clip(u[:, 2] / vv, -1, 1))
        alpha = np.column_stack((np.clip(alpha_v, 0.0, None), alpha_gamma, alpha_chi))
        a = 1.0 - np.exp(-dt / g.tau_v)
        diff = alpha - self.bar
        diff[:, 1:] = wrap_angle(diff[:, 1:])
        self.bar = self.bar + a * diff
        self.bar[:, 1:] = wrap_angle(self.bar[:, 1:])
        bar_dot = (alpha - self.bar) / g.tau_v
        bar_dot[:, 1:] = wrap_angle(alpha[:, 1:] - self.bar[:, 1:]) / g.tau_v
        s2 = s - self.bar
        s2[:, 1:] = wrap_angle(s2[:, 1:])
        c = s + taus * (-g.k2 * s2 + bar_dot - w[:, 3:])
        vel_c = clip_velocity(
            velocity_from_polar(np.maximum(c[:, 0], 0.0), c[:, 1], c[:, 2]), self.lim
        )
        cmd = to_command(
            vel_c,
            self.cmd[:, 2],
            dt,
            self.lim,
            g.hover_speed,
            np.hypot(state.own_vel[:, 0], state.own_vel[:, 1]),
        )
        self.cmd = np.column_stack((cmd.speed, cmd.gamma, cmd.chi))
        f = np.column_stack(
            (
                velocity_from_polar(v, gamma, chi),
                (self.cmd[:, 0] - v) / taus[0],
                wrap_angle(self.cmd[:, 1] - gamma) / taus[1],
                wrap_angle(self.cmd[:, 2] - chi) / taus[2],
            )
        )
        self.obs.predict(f, dt)
        return cmd
