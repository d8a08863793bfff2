"""The robust SMDO + DSC formation law (``smdo-dsc``; ``dsc`` is the same without observer).

Departures from the paper, and why (docs/control.md):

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
* Step 1's derivative dū/dt is analytic (:func:`desired_accel`, the measured velocity
  standing for ẋ), the filter's only where u_d is clipped or rate-limited; and the law's
  acceleration −k2 S2 + dū/dt − ω̂_V goes to the autopilot as a feed-forward
  (``Gains.feedforward``; ``k2 = 0`` leaves step 2 to the autopilot's own loop), the
  observer's model saturating and jerk-limiting as the autopilot does. Gains for a real
  autopilot come from :mod:`shared.control.design` (docs/control.md).
* Measurement delay: ω̂_V enters step 2 through a first-order lag τ_w (four
  control periods), the observer is linear inside its boundary layer (smdo.py),
  and its model rate can use the command issued ``delay_s`` ago
  (the one a delayed measurement answers, Smith-predictor style). Without
  either, 40–80 ms of telemetry latency drove the velocity observer into a
  ~2.4 Hz limit cycle (ω̂_V a ~0.6 m/s² vector turning ~34° per sample).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from shared.control.gains import CommandLimits, Gains
from shared.control.saturation import clip_velocity, to_command
from shared.control.smdo import SuperTwistingObserver
from shared.control.types import (
    Command,
    FleetState,
    NeighbourInputs,
    Reference,
    pin_denominator,
)
from shared.frames import F64, polar_from_velocity, wrap_angle

# The longest control period, as a fraction of the nominal lag τ_v, at which the
# acceleration goes to the autopilot as a feed-forward (50 Hz and 25 Hz laws at τ_v 0.35 s).
FF_MAX_PERIOD = 0.25

__all__ = [
    "FF_MAX_PERIOD",
    "FormationController",
    "consensus_velocity",
    "desired_accel",
    "desired_velocity",
]


def desired_velocity(
    state: FleetState, ref: Reference, nb: NeighbourInputs, k1: float | F64
) -> F64:
    """Step 1 without observer: the desired velocity (N, 3), a fresh array.

    ``u_d = [Σ a_ij (ẋ_j + ṗ_i − ṗ_j) + b_i ṙ_i − k1 e_i] / (d_i + b_i)`` with the
    formation error ``e_i = (d_i + b_i)(x_i − r_i) − Σ_j a_ij (x_j − r_j)``, i.e.
    ``u_d = ṙ_i − k1 (x_i − r_i) + (k1 Σ_j a_ij (x_j − r_j) + Σ_j a_ij (ẋ_j − ṙ_j)) / (d_i + b_i)``.
    A drone with no live neighbour and no pin falls back to tracking its own
    reference (b_i = 1), so losing every link never leaves it without a target.
    """
    u = np.asfortranarray(nb.consensus_term(k1))
    err = np.subtract(state.pos, ref.pos, order="F")
    err *= k1
    u -= err
    u += ref.vel
    return u


def consensus_velocity(
    state: FleetState, ref: Reference, nb: NeighbourInputs, k1: float | F64
) -> tuple[F64, F64]:
    """Step 1 without observer: (formation error e_i, desired velocity) both (N, 3)."""
    w = nb.weight
    d = w.sum(axis=1)
    pin = np.where(d + nb.pin > 1e-9, nb.pin, 1.0)
    # Σ_j a_ij (x_i − r_i − (x_j − r_j)) + b_i (x_i − r_i)
    sum_pos, _ = nb.offset_sums()
    e = (d + pin)[:, None] * (state.pos - ref.pos) - sum_pos
    return e, desired_velocity(state, ref, nb, k1)


def desired_accel(state: FleetState, ref: Reference, nb: NeighbourInputs, k1: float | F64) -> F64:
    """du_d/dt of :func:`desired_velocity` (N, 3) m/s², a fresh array.

    Differentiating u_d = ṙ_i − k1 (x_i − r_i) + (k1 Σ a_ij (x_j − r_j) + Σ a_ij (ẋ_j − ṙ_j))
    / (d_i + b_i) term by term, with the measured velocity standing for ẋ_i:

        du_d/dt = r̈_i − k1 (ẋ_i − ṙ_i) + (k1 Σ a_ij (ẋ_j − ṙ_j) + Σ a_ij (ẍ_j − r̈_j)) / (d_i + b_i)

    The neighbours' acceleration errors ẍ_j − r̈_j are not measured and taken as zero
    (each neighbour's own law drives them to zero), and the position-channel estimate
    ω̂_p is taken as constant over a step (its rate is bounded by L_pos). Position noise
    never enters: differentiating −k1·x_meas through the filter of τ_f multiplied it by
    about k1·τ_v/τ_f ≈ 17 into the command (26 measured, tests/shared/control/test_noise_gain.py).
    """
    _, sum_vel = nb.offset_sums()
    out: F64 = np.asfortranarray(sum_vel / pin_denominator(nb.weight, nb.pin)[:, None])
    own = np.subtract(state.vel, ref.vel, order="F")
    out -= own
    out *= k1
    out += ref.acc
    return out


def _limit_rate(a: F64, lim_xy: float, lim_z: float) -> np.ndarray | None:
    """Scale each row's horizontal part to norm ≤ ``lim_xy`` and clamp its vertical part to
    ±``lim_z``, in place; the mask of the rows changed, or None when none was (or both
    limits are infinite)."""
    if math.isinf(lim_xy) and math.isinf(lim_z):
        return None
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    h2 = ax * ax + ay * ay
    over_xy = h2 > lim_xy * lim_xy
    over = over_xy | (np.abs(az) > lim_z)
    if not np.count_nonzero(over):
        return None
    if np.count_nonzero(over_xy):
        k = np.where(over_xy, lim_xy / np.sqrt(np.maximum(h2, 1e-300)), 1.0)
        ax *= k
        ay *= k
    np.clip(az, -lim_z, lim_z, out=az)
    return over


@dataclass
class _TrackLags:
    """The actuator lags along (τ_v) and across (τ_χ right, τ_γ up) the current track.

    ``apply(c)`` is T·diag(τ)·Tᵀ·c without forming T: since T is orthonormal,
    T·diag(τ)·Tᵀ = τ_v·I + (τ_χ − τ_v)·r rᵀ + (τ_γ − τ_v)·u uᵀ with r, u the
    right and up axes of the velocity direction (no trigonometry needed).
    With τ_χ = τ_v (the default gains) the r term vanishes and is skipped.
    """

    speed_xy: F64  # (N,) horizontal speed
    cx: F64  # course direction (cos χ, sin χ) of the velocity, (1, 0) below 1 mm/s
    sx: F64
    cg: F64  # (cos γ, sin γ), (1, 0) at rest
    sg: F64
    up: F64  # (N, 3)
    tau_v: float
    d_right: F64 | None  # (N,) τ_right − τ_v, None when that is zero for every drone
    d_up: F64  # (N,) τ_up − τ_v
    _right: F64 | None = field(default=None, repr=False)

    @staticmethod
    def of(vel: F64, g: Gains) -> _TrackLags:
        """The lags at velocities ``vel`` (N, 3); column-major (F-order) arrays are fastest."""
        vx, vy, vz = vel[:, 0], vel[:, 1], vel[:, 2]
        n = vel.shape[0]
        vxy = vx * vx
        vxy += vy * vy
        speed = vz * vz
        speed += vxy
        np.sqrt(speed, out=speed)
        np.sqrt(vxy, out=vxy)
        flat = vxy > 1e-3
        all_flat = np.count_nonzero(flat) == n
        inv = np.divide(1.0, vxy, out=np.zeros(n), where=True if all_flat else flat)
        cx, sx = vx * inv, vy * inv
        if not all_flat:
            cx[~flat] = 1.0  # no horizontal direction: north, by convention
        moving = speed > 1e-12
        all_moving = np.count_nonzero(moving) == n
        if all_moving:
            np.divide(1.0, speed, out=inv)
        else:
            inv = np.divide(1.0, speed, out=np.zeros(n), where=moving)
        cg, sg = vxy * inv, vz * inv
        if not all_moving:
            cg[~moving] = 1.0
        up = np.empty((n, 3), order="F")
        np.negative(sg, out=inv)
        np.multiply(inv, cx, out=up[:, 0])
        np.multiply(inv, sx, out=up[:, 1])
        up[:, 2] = cg
        blend = speed
        blend *= 1.0 / g.hover_speed
        np.minimum(blend, 1.0, out=blend)
        d_right = None if g.tau_chi == g.tau_v else blend * (g.tau_chi - g.tau_v)
        blend *= g.tau_gamma - g.tau_v
        return _TrackLags(
            speed_xy=vxy,
            cx=cx,
            sx=sx,
            cg=cg,
            sg=sg,
            up=up,
            tau_v=g.tau_v,
            d_right=d_right,
            d_up=blend,
        )

    @property
    def right(self) -> F64:
        r = self._right
        if r is None:
            r = self._right = np.stack((-self.sx, self.cx, np.zeros_like(self.cx)), axis=1)
        return r

    @property
    def fwd(self) -> F64:
        return np.stack((self.cg * self.cx, self.cg * self.sx, self.sg), axis=1)

    def apply(self, c: F64, inverse: bool = False) -> F64:
        """T·diag(τ)·Tᵀ·c, or with 1/τ when ``inverse`` (a fresh array)."""
        tv, du, dr = self.tau_v, self.d_up, self.d_right
        if inverse:
            tv = 1.0 / tv
            du = 1.0 / (self.tau_v + du) - tv
            dr = None if dr is None else 1.0 / (self.tau_v + dr) - tv
        up = self.up
        k = np.einsum("ni,ni->n", up, c)
        k *= du
        out: F64 = up * k[:, None]
        if dr is not None:
            right = self.right
            kr = np.einsum("ni,ni->n", right, c)
            kr *= dr
            out += right * kr[:, None]
        out += tv * c
        return out


@dataclass
class _StepConstants:
    dt: float = math.nan
    a: float = 0.0  # DSC filter gain 1 − exp(−dt/τ_f)
    rate: float = 0.0  # (1 − a)/τ_f: the filter's derivative per unit of (u_d − ū) before
    delay: int = 0  # control steps of measurement delay the observer's model accounts for
    b: float = 1.0  # gain 1 − exp(−dt/τ_w) of the filter on ω̂_V, τ_w = tau_w_steps·dt


class FormationController:
    """Robust SMDO + DSC for N drones; ``use_observer=False`` gives the ``dsc`` baseline.

    One six-channel observer holds the position (x, y, z) and velocity (north, east,
    up) channels side by side; ``estimates`` is its (N, 6) ω̂ (updated in place).
    """

    def __init__(
        self, n: int, gains: Gains, limits: CommandLimits, *, use_observer: bool = True
    ) -> None:
        self.n = n
        self.g = gains
        self.lim = limits
        self.use_observer = use_observer
        self._k1 = gains.k1_axes  # per axis where the vertical differs (built once)
        l1p, l2p = gains.lambda_pos
        l1v, l2v = gains.lambda_vel
        self.obs = SuperTwistingObserver(
            n,
            np.array([l1p, l1p, l1p, l1v, l1v, l1v]),
            np.array([l2p, l2p, l2p, l2v, l2v, l2v]),
            fn=gains.observer,
            boundary=gains.boundary,
        )
        self.u_bar = np.zeros((n, 3), order="F")
        self.vel_cmd = np.zeros((n, 3), order="F")
        self.chi_cmd = np.zeros(n)
        self._k = _StepConstants()
        # The commands of the last ``delay`` steps and this one: hist[0] is the one the
        # delayed measurement answers (the observer's model input).
        self._hist: deque[Command] = deque([Command.hold(n)], maxlen=1)
        self._w = np.zeros((n, 3), order="F")  # filtered ω̂_V entering step 2
        # the observer model's acceleration, where it is jerk-limited (Gains.jerk_*)
        self._a_model = np.zeros((n, 3), order="F")
        self._started = False

    @property
    def estimates(self) -> F64:
        """(N, 6): ω̂ of the x, y, z and velocity (north, east, up) channels."""
        return self.obs.estimate

    def reset(self, state: FleetState) -> None:
        vel = state.own_vel
        x = np.empty((self.n, 6), order="F")
        x[:, :3] = state.pos
        x[:, 3:] = vel
        self.obs.reset(x)
        self.u_bar = np.array(vel, dtype=np.float64, copy=True, order="F")
        self.vel_cmd = self.u_bar.copy()
        self.chi_cmd = polar_from_velocity(vel)[2]
        # Before the first commands the drones were flying (or holding) their velocity.
        hold = Command.from_velocity(self.u_bar.copy(), self.chi_cmd.copy())
        self._hist = deque([hold], maxlen=1)
        self._w = np.zeros((self.n, 3), order="F")
        self._a_model = np.zeros((self.n, 3), order="F")
        self._started = True

    def _constants(self, dt: float) -> _StepConstants:
        k = self._k
        if k.dt != dt:
            g = self.g
            a = 1.0 - math.exp(-dt / g.tau_f)
            d = max(0, math.floor(g.delay_s / dt + 0.5))
            b = 1.0 - math.exp(-1.0 / g.tau_w_steps) if g.tau_w_steps > 0 else 1.0
            k = self._k = _StepConstants(dt, a, (1.0 - a) / g.tau_f, d, b)
        return k

    def _delayed(self, cmd: Command, delay: int) -> Command:
        """Record ``cmd`` and return the one issued ``delay`` steps before it (before the
        first ones, a hold at the filtered velocity): the command the measured velocity,
        ``delay`` steps old, answers."""
        h = self._hist
        if h.maxlen != delay + 1:  # the first step, or a new control rate
            h = self._hist = deque([h[0]] * (delay + 1), maxlen=delay + 1)
        h.append(cmd)
        return h[0]

    def step(self, state: FleetState, ref: Reference, nb: NeighbourInputs, dt: float) -> Command:
        """One control period: measurements in, (v_c, γ_c, χ_c) out (with the acceleration
        feed-forward attached when ``Gains.feedforward``)."""
        if not self._started:
            self.reset(state)
        g = self.g
        kc = self._constants(dt)
        # The analytic dū/dt and the feed-forward are the continuous-time law's, valid for
        # a period short against the autopilot's lag τ_v. At a period near it (a 5 Hz law)
        # the held feed-forward overshoots what the autopilot's loop would have tapered,
        # and the analytic derivative's velocity feedback, −k1·dt·V per period on top of
        # step 2's, leaves the discrete loop little margin: a slow law keeps the filter's
        # derivative and folds the acceleration into the setpoint.
        fast = dt <= FF_MAX_PERIOD * g.tau_v
        ff = g.feedforward and g.vehicle_model != "paper" and fast
        # Column-major (F-order) working arrays: every per-axis operation below then
        # runs over contiguous memory (a no-op when the caller's arrays already are).
        vel = np.asfortranarray(state.own_vel, dtype=np.float64)
        est: F64 | None = None
        if self.use_observer:
            grounded = state.on_ground
            frozen = None
            if grounded is not None and np.count_nonzero(grounded):
                frozen = grounded[:, None]
            x = np.empty((self.n, 6), order="F")
            x[:, :3] = state.pos
            x[:, 3:] = vel
            est = self.obs.correct(x, dt, frozen)
            if frozen is not None:
                # Sitting on the ground is not a disturbance: start afresh at lift-off.
                np.copyto(est, 0.0, where=frozen)
                np.copyto(self._w, 0.0, where=frozen)
                np.copyto(self._a_model, 0.0, where=frozen)
        # Step 1: the desired velocity, less the position-channel disturbance, clipped.
        u_d = desired_velocity(state, ref, nb, self._k1)
        if est is not None:
            u_d -= est[:, :3]
        unclipped = u_d.copy(order="F")
        clip_velocity(u_d, self.lim, out=u_d)
        clipped = np.any(unclipped != u_d, axis=1)
        # dū/dt, analytically where u_d is not clipped (desired_accel: it differentiates
        # the measured position through the measured velocity, never the noisy position
        # itself); where it is, the filter's own derivative (a clipped u_d is not smooth).
        du = desired_accel(state, ref, nb, self._k1) if fast else None
        # DSC filter ū ← ū + a (u_d − ū), exact for a first-order lag of constant τ_f,
        # its step limited to what the autopilot's acceleration limits allow.
        step = u_d
        step -= self.u_bar
        step *= kc.a
        limited = _limit_rate(step, g.accel_xy * dt, g.accel_z * dt)
        u_bar = self.u_bar
        u_bar += step
        if du is None:
            # the filter's derivative (u_d − ū)/τ_f after the update, rate·(u_d − ū) before
            du = np.multiply(step, kc.rate / kc.a, order="F")
        else:
            filt = clipped
            if limited is not None:
                filt |= limited
            if np.count_nonzero(filt):
                du[filt] = step[filt] * (1.0 / dt)
        # Step 2: S2 = V − ū;  the acceleration the law asks, a = −k2 S2 + dū/dt − ω̂_V.
        corr = u_bar - vel
        corr *= g.k2 if g.k2 > 0.0 else 1.0 / g.tau_v  # k2 = 0: the autopilot's own 1/τ
        acc = du
        if est is not None:
            # ω̂_V through its own first-order lag τ_w (exact discretisation): the
            # observer's ~2 Hz loop sees a sample or two of measurement delay as phase
            # lag and would otherwise ring through the command (a limit cycle).
            w = est[:, 3:]
            if kc.b < 1.0:
                w = self._w
                w += kc.b * (est[:, 3:] - w)
            acc -= w
        lags = _TrackLags.of(vel, g)
        if ff:
            # The autopilot adds ``acc`` itself: the setpoint carries the feedback alone,
            # V + T·diag(τ)·Tᵀ·k2 (ū − V), which is ū when k2 = 1/τ; with k2 = 0 it is ū
            # itself, the autopilot's own velocity loop closing step 2 (see Gains.k2).
            _limit_rate(
                acc, min(g.accel_xy, self.lim.max_accel), min(g.accel_z, self.lim.max_accel)
            )
            if g.k2 <= 0.0:
                vel_c = u_bar.copy(order="F")
            else:
                vel_c = lags.apply(corr)
                vel_c += vel
        else:
            corr += acc
            vel_c = lags.apply(corr)
            vel_c += vel
        clip_velocity(vel_c, self.lim, out=vel_c)
        cmd = to_command(vel_c, self.chi_cmd, dt, self.lim, g.hover_speed, lags.speed_xy)
        if ff:
            cmd = cmd.with_targets(accel=np.array(acc, dtype=np.float64))
        model_cmd = cmd if kc.delay == 0 else self._delayed(cmd, kc.delay)
        self.vel_cmd = cmd.velocity()
        self.chi_cmd = cmd.chi
        if self.use_observer:
            f = np.empty((self.n, 6), order="F")
            f[:, :3] = vel
            f[:, 3:] = self._model_rate(vel, model_cmd, lags, dt)
            self.obs.predict(f, dt)
        return cmd

    def _model_rate(self, vel: F64, cmd: Command, lags: _TrackLags, dt: float) -> F64:
        """Nominal dV/dt of the measured velocity ``vel`` under ``cmd`` (the observer's f)
        over the next ``dt`` s."""
        cart = lags.apply(cmd.velocity() - vel, inverse=True)
        if self.g.vehicle_model != "paper":
            if cmd.accel is not None:
                cart += cmd.accel
            # The autopilot limits its target's acceleration, and that acceleration's
            # rate: a response held at either limit is the model's, not a disturbance
            # for the observer to cancel.
            g = self.g
            _limit_rate(cart, g.accel_xy, g.accel_z)
            if not (math.isinf(g.jerk_xy) and math.isinf(g.jerk_z)):
                a = self._a_model
                cart -= a
                _limit_rate(cart, g.jerk_xy * dt, g.jerk_z * dt)
                a += cart
                return a.copy(order="F")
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
