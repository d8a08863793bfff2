"""The robust SMDO + DSC formation law (``smdo-dsc``; ``dsc`` is the same without observer).

Departures from the paper, and why (see README, "Control core"):

* Step 1 is written for the three position channels at once: the consensus
  and pinning errors give a desired *inertial velocity vector*
  ``u_d = [Σ a_ij (ẋ_j + ṗ_i − ṗ_j) + b_i ṙ_i − k1 e_i] / (d_i + b_i) − ω̂_p``
  instead of the paper's per-axis divisions by d_ii·cosγ·cosχ, which are
  singular at χ = ±90° (a leader flying due east).
* The DSC filter has its own constant τ_f (default 0.05 s) and an exact
  discretisation, instead of reusing the actuator constant τ_v (which made
  tracking ~10× worse in our runs).
* Step 2 runs on the Cartesian velocity: S2 = V − ū_d and
  ``V_c = V + T·diag(τ_v, τ_χ, τ_γ)·Tᵀ·(−k2 S2 + dū_d/dt − ω̂_V)`` with T the
  (forward, right, up) axes of the current velocity, i.e. the paper's speed,
  course and flight-path lags acting along and across the track. Near hover
  (|V| < hover_speed) γ and χ are noise, so the lags blend to the isotropic
  τ_v, and the velocity-channel observer (the paper's v, γ, χ channels in
  Cartesian components) stays well defined. The result is expressed as
  (v_c, γ_c, χ_c) at the end.
* Commands are saturated (speed, climb, descent, turn rate) and the filter
  state is fed the saturated u_d, so nothing winds up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.control.gains import CommandLimits, Gains
from shared.control.saturation import clip_velocity, to_command
from shared.control.smdo import SuperTwistingObserver
from shared.control.types import Command, FleetState, NeighbourInputs, Reference
from shared.frames import F64, polar_from_velocity, wrap_angle

__all__ = ["FormationController", "consensus_velocity"]


def consensus_velocity(
    state: FleetState, ref: Reference, nb: NeighbourInputs, k1: float
) -> tuple[F64, F64]:
    """Step 1 without observer: (formation error e_i, desired velocity) both (N, 3).

    A drone with no live neighbour and no pin falls back to tracking its own
    reference (b_i = 1), so losing every link never leaves it without a target.
    """
    w = nb.weight
    d = w.sum(axis=1)
    pin = np.where(d + nb.pin > 1e-9, nb.pin, 1.0)
    err_self = state.pos - ref.pos
    # Σ_j a_ij (x_i − r_i − (x_j − r_j)) + b_i (x_i − r_i), and the feed-forward
    # Σ_j a_ij (ẋ_j + ṙ_i − ṙ_j) + b_i ṙ_i, as weighted sums over the K neighbours.
    sum_pos, sum_vel = nb.offset_sums()
    dp = (d + pin)[:, None]
    e = dp * err_self - sum_pos
    ff = dp * ref.vel + sum_vel
    u_d = (ff - k1 * e) / dp
    return e, u_d


@dataclass(frozen=True)
class _TrackLags:
    """The actuator lags along (τ_v) and across (τ_χ right, τ_γ up) the current track.

    ``apply(c)`` is T·diag(τ)·Tᵀ·c without forming T: since T is orthonormal,
    T·diag(τ)·Tᵀ = τ_v·I + (τ_χ − τ_v)·r rᵀ + (τ_γ − τ_v)·u uᵀ with r, u the
    right and up axes of the velocity direction (no trigonometry needed).
    """

    fwd: F64  # (N, 3)
    right: F64
    up: F64
    tau_v: float
    tau_right: F64  # (N,)
    tau_up: F64

    @staticmethod
    def of(vel: F64, g: Gains) -> _TrackLags:
        vxy = np.hypot(vel[:, 0], vel[:, 1])
        speed = np.hypot(vxy, vel[:, 2])
        flat = vxy > 1e-3
        cx = np.where(flat, vel[:, 0] / np.where(flat, vxy, 1.0), 1.0)
        sx = np.where(flat, vel[:, 1] / np.where(flat, vxy, 1.0), 0.0)
        moving = speed > 1e-12
        cg = np.where(moving, vxy / np.where(moving, speed, 1.0), 1.0)
        sg = np.where(moving, vel[:, 2] / np.where(moving, speed, 1.0), 0.0)
        z = np.zeros_like(cx)
        blend = np.clip(speed / g.hover_speed, 0.0, 1.0)
        return _TrackLags(
            fwd=np.stack((cg * cx, cg * sx, sg), axis=1),
            right=np.stack((-sx, cx, z), axis=1),
            up=np.stack((-sg * cx, -sg * sx, cg), axis=1),
            tau_v=g.tau_v,
            tau_right=g.tau_v + blend * (g.tau_chi - g.tau_v),
            tau_up=g.tau_v + blend * (g.tau_gamma - g.tau_v),
        )

    def apply(self, c: F64, inverse: bool = False) -> F64:
        """T·diag(τ)·Tᵀ·c, or with 1/τ when ``inverse``."""
        tv, tr, tu = self.tau_v, self.tau_right, self.tau_up
        if inverse:
            tv, tr, tu = 1.0 / tv, 1.0 / tr, 1.0 / tu
        rc = np.einsum("ni,ni->n", self.right, c)
        uc = np.einsum("ni,ni->n", self.up, c)
        out: F64 = (
            tv * c + ((tr - tv) * rc)[:, None] * self.right + ((tu - tv) * uc)[:, None] * self.up
        )
        return out


class FormationController:
    """Robust SMDO + DSC for N drones; ``use_observer=False`` gives the ``dsc`` baseline."""

    def __init__(
        self, n: int, gains: Gains, limits: CommandLimits, *, use_observer: bool = True
    ) -> None:
        self.n = n
        self.g = gains
        self.lim = limits
        self.use_observer = use_observer
        l1p, l2p = gains.lambda_pos
        l1v, l2v = gains.lambda_vel
        self.obs_pos = SuperTwistingObserver(
            n, np.full(3, l1p), np.full(3, l2p), fn=gains.observer, boundary=gains.boundary
        )
        self.obs_vel = SuperTwistingObserver(
            n, np.full(3, l1v), np.full(3, l2v), fn=gains.observer, boundary=gains.boundary
        )
        self.u_bar = np.zeros((n, 3))
        self.vel_cmd = np.zeros((n, 3))
        self.chi_cmd = np.zeros(n)
        self._started = False

    @property
    def estimates(self) -> F64:
        """(N, 6): ω̂ of the x, y, z and velocity (north, east, up) channels."""
        return np.concatenate((self.obs_pos.estimate, self.obs_vel.estimate), axis=1)

    def reset(self, state: FleetState) -> None:
        vel = state.own_vel
        self.obs_pos.reset(state.pos)
        self.obs_vel.reset(vel)
        self.u_bar = vel.copy()
        self.vel_cmd = vel.copy()
        self.chi_cmd = polar_from_velocity(vel)[2]
        self._started = True

    def step(self, state: FleetState, ref: Reference, nb: NeighbourInputs, dt: float) -> Command:
        """One control period: measurements in, (v_c, γ_c, χ_c) out."""
        if not self._started:
            self.reset(state)
        g = self.g
        vel = state.own_vel
        lags = _TrackLags.of(vel, g)
        if self.use_observer:
            grounded = None if state.on_ground is None else state.on_ground[:, None]
            w_p = self.obs_pos.update(state.pos, vel, dt, grounded)
            w_v = self.obs_vel.correct(vel, dt, grounded)
            if grounded is not None and grounded.any():
                # Sitting on the ground is not a disturbance: start afresh at lift-off.
                self.obs_pos.estimate = np.where(grounded, 0.0, self.obs_pos.estimate)
                self.obs_vel.estimate = np.where(grounded, 0.0, self.obs_vel.estimate)
                w_p = self.obs_pos.estimate
                w_v = self.obs_vel.estimate
        else:
            w_p = np.zeros((self.n, 3))
            w_v = w_p
        _, u_d = consensus_velocity(state, ref, nb, g.k1)
        u_d = clip_velocity(u_d - w_p, self.lim)
        a = 1.0 - np.exp(-dt / g.tau_f)
        self.u_bar = self.u_bar + a * (u_d - self.u_bar)
        u_bar_dot = (u_d - self.u_bar) / g.tau_f
        s2 = vel - self.u_bar
        corr = -g.k2 * s2 + u_bar_dot - w_v
        vel_c = vel + lags.apply(corr)
        vel_c = clip_velocity(vel_c, self.lim)
        cmd = to_command(
            vel_c,
            self.chi_cmd,
            dt,
            self.lim,
            g.hover_speed,
            np.hypot(state.own_vel[:, 0], state.own_vel[:, 1]),
        )
        self.vel_cmd = cmd.velocity()
        self.chi_cmd = cmd.chi
        if self.use_observer:
            self.obs_vel.predict(self._model_rate(vel, cmd, lags), dt)
        return cmd

    def _model_rate(self, vel: F64, cmd: Command, lags: _TrackLags) -> F64:
        """Nominal dV/dt under the command just issued (the observer's f)."""
        cart = lags.apply(self.vel_cmd - vel, inverse=True)
        if self.g.vehicle_model != "seed":
            return cart
        # The paper's lags act on (v, γ, χ); map their rates through ∂V/∂(v, γ, χ).
        g = self.g
        v, gamma, chi = polar_from_velocity(vel)
        rates = (
            lags.fwd * ((cmd.speed - v) / g.tau_v)[:, None]
            + lags.up * (v * wrap_angle(cmd.gamma - gamma) / g.tau_gamma)[:, None]
            + lags.right * (v * np.cos(gamma) * wrap_angle(cmd.chi - chi) / g.tau_chi)[:, None]
        )
        slow = (np.linalg.norm(vel, axis=1) < g.hover_speed)[:, None]
        out: F64 = np.where(slow, cart, rates)
        return out
