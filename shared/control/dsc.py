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

import numpy as np

from shared.control.gains import CommandLimits, Gains
from shared.control.saturation import clip_velocity, to_command
from shared.control.smdo import SuperTwistingObserver
from shared.control.types import Command, FleetState, NeighbourInputs, Reference
from shared.frames import F64, polar_from_velocity, rotation_and_derivatives, wrap_angle

__all__ = ["FormationController", "consensus_velocity"]


def consensus_velocity(
    state: FleetState, ref: Reference, nb: NeighbourInputs, k1: float
) -> tuple[F64, F64]:
    """Step 1 without observer: (formation error e_i, desired velocity) both (N, 3).

    A drone with no live neighbour and no pin falls back to tracking its own
    reference (b_i = 1), so losing every link never leaves it without a target.
    """
    w = nb.weight[..., None]
    d = nb.weight.sum(axis=1)
    pin = np.where(d + nb.pin > 1e-9, nb.pin, 1.0)
    err_self = state.pos - ref.pos
    err_nbr = nb.pos - nb.ref_pos
    e = d[:, None] * err_self - (w * err_nbr).sum(axis=1) + pin[:, None] * err_self
    ff = (w * (nb.vel + ref.vel[:, None, :] - nb.ref_vel)).sum(axis=1) + pin[:, None] * ref.vel
    u_d = (ff - k1 * e) / (d + pin)[:, None]
    return e, u_d


def _track_axes(vel: F64) -> F64:
    """(N, 3, 3) columns = forward, right, up of the velocity direction."""
    _, gamma, chi = polar_from_velocity(vel)
    z = np.zeros_like(chi)
    T, _, _ = rotation_and_derivatives(chi, gamma, z, z, z, z)
    return T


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

    def _lag_matrix(self, vel: F64) -> tuple[F64, F64]:
        """T·diag(τ)·Tᵀ and its inverse for the current velocities."""
        g = self.g
        speed = np.linalg.norm(vel, axis=1)
        blend = np.clip(speed / g.hover_speed, 0.0, 1.0)
        taus = np.stack(
            (
                np.full(self.n, g.tau_v),
                g.tau_v + blend * (g.tau_chi - g.tau_v),
                g.tau_v + blend * (g.tau_gamma - g.tau_v),
            ),
            axis=1,
        )
        T = _track_axes(vel)
        M = np.einsum("nij,nj,nkj->nik", T, taus, T)
        Minv = np.einsum("nij,nj,nkj->nik", T, 1.0 / taus, T)
        return M, Minv

    def step(self, state: FleetState, ref: Reference, nb: NeighbourInputs, dt: float) -> Command:
        """One control period: measurements in, (v_c, γ_c, χ_c) out."""
        if not self._started:
            self.reset(state)
        g = self.g
        vel = state.own_vel
        M, Minv = self._lag_matrix(vel)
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
        vel_c = vel + np.einsum("nij,nj->ni", M, corr)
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
            self.obs_vel.predict(self._model_rate(vel, cmd, Minv), dt)
        return cmd

    def _model_rate(self, vel: F64, cmd: Command, Minv: F64) -> F64:
        """Nominal dV/dt under the command just issued (the observer's f)."""
        cart: F64 = np.einsum("nij,nj->ni", Minv, self.vel_cmd - vel)
        if self.g.vehicle_model != "seed":
            return cart
        # The paper's lags act on (v, γ, χ); map their rates through ∂V/∂(v, γ, χ).
        g = self.g
        v, gamma, chi = polar_from_velocity(vel)
        T = _track_axes(vel)
        rates = (
            T[:, :, 0] * ((cmd.speed - v) / g.tau_v)[:, None]
            + T[:, :, 2] * (v * wrap_angle(cmd.gamma - gamma) / g.tau_gamma)[:, None]
            + T[:, :, 1] * (v * np.cos(gamma) * wrap_angle(cmd.chi - chi) / g.tau_chi)[:, None]
        )
        slow = (np.linalg.norm(vel, axis=1) < g.hover_speed)[:, None]
        out: F64 = np.where(slow, cart, rates)
        return out
