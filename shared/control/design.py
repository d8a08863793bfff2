"""Gains designed against an autopilot's identified guided velocity response.

The law hands its velocity setpoint ū and acceleration a = dū/dt − ω̂_V to the autopilot
(``Gains.feedforward``) and lets the autopilot's own loop close step 2 (``Gains.k2 = 0``):
ArduCopter steers an internal velocity target towards the setpoint with the gain J/A
(PSC_JERK_XY over WPNAV_ACCEL: a 0.5 s lag at stock values) plus the feed-forward, then
tracks that target with its position and velocity PIDs; PX4's offboard velocity PID acts on
the setpoint plus the feed-forward directly (docs/autopilot-response.md).

Design of step 1 (position error → ū, gain k1). With the feed-forward, the autopilot's
velocity follows ū up to a residual first-order lag τ_r — the airframe's attitude and
thrust response, plus half a control period of zero-order hold — and a measurement delay T
(the latency of the position the law is given: the telemetry's, or none where an
estimator carries the position to the loop time with the measured velocity; its
extrapolation, x̂ = x(t−T) + ẋ(t−T)·T, has the phase atan(ωT) − ωT, under 0.1° at
crossover for T = 65 ms). The loop from the position error to the position is then

    L(s) = k1 · e^{−sT} / (s (τ_r s + 1)),

whose phase margin at the crossover ω_c (|L(jω_c)| = 1) is
``90° − atan(ω_c τ_r) − ω_c T``. :func:`step1_gain` picks the largest k1 (capped at the
rehearsal-tuned 2.5 1/s) whose margin is at least the one asked (60° by default), per
axis: horizontally τ_r is the attitude response, vertically the throttle loop's
(``Gains.k1_z``; ArduCopter's is about five times slower). The
lag the setpoint itself meets in the autopilot, A/J, does not enter: the feed-forward
carries it, and the velocity-channel observer's model holds it (``Gains.tau_v`` /
``tau_gamma`` are that lag, ``accel_xy`` / ``accel_z`` the limits at which the model
saturates). Neglected: the position-channel observer's integral action (its gain
λ1 ≈ 1 1/s^½ adds a few degrees of lag below crossover) and the autopilot's own position
target, which its PID holds to the shaped trajectory.

Units SI (s, m/s², rad); no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol

from shared.control.gains import Gains

__all__ = [
    "FF_NOISE_MAX",
    "AutopilotResponse",
    "GuidedLimits",
    "autopilot_gains",
    "noisy_velocity_gains",
    "phase_margin",
    "step1_gain",
]

K1_MAX = 2.5  # 1/s, the step-1 gain the rehearsal tunes on an ideal velocity loop
# m/s³, the velocity-channel observer's disturbance-rate bound through an autopilot: its
# own velocity PID and position target reject the fast part of a gust; at 3 m/s³ and
# above the observer → feed-forward → jerk-limited response loop fell, on grid-100 with
# rtk fixes (velocity held at 20 Hz, 40 ms late) in 6 m/s wind, into a 10 m limit cycle
# at the acceleration limits for a few drones (at 2: 4.8 cm RMS, none).
L_VEL_AUTOPILOT = 2.0
# m/s², the white acceleration k1·σ_v that step 1's analytic derivative, −k1·(V − ṙ),
# may put into the feed-forward from the measured velocity's noise σ_v: k1 is capped at
# this over σ_v. Through the jerk-limited autopilot the law held the sensor's floor with
# gps velocities (10 cm/s) up to k1 2.0 and diverged above (2.25: 3.5 m RMS, 2.5: 4.5 m;
# default show, 6 m/s wind); 0.15 keeps a third of that margin.
FF_NOISE_MAX = 0.15
# m/s, white velocity noise per axis of an autopilot's EKF output (the ``ekf`` sensor preset)
EKF_VEL_NOISE = 0.02


class GuidedLimits(Protocol):
    """What the design reads of an autopilot's parameter set (SI), e.g.
    :class:`shared.control.autopilot.AutopilotParams`."""

    @property
    def accel_xy(self) -> float: ...
    @property
    def accel_up(self) -> float: ...
    @property
    def accel_down(self) -> float: ...
    @property
    def jerk_xy(self) -> float: ...
    @property
    def jerk_z(self) -> float: ...
    @property
    def vel_p_xy(self) -> float: ...
    @property
    def vel_p_z(self) -> float: ...
    @property
    def tau_xy(self) -> float: ...
    @property
    def tau_z(self) -> float: ...
    @property
    def shape_setpoint(self) -> bool: ...
    @property
    def accz_i(self) -> float: ...


@dataclass(frozen=True)
class AutopilotResponse:
    """The guided velocity response the law is designed against (s, m/s²).

    ``lag_xy`` / ``lag_z``: first-order lag of the autopilot's velocity target behind a
    setpoint step (A/J where it shapes the setpoint, 1/P of its velocity loop where it does
    not); ``accel_xy`` / ``accel_z``: the acceleration limits of that target;
    ``residual_xy`` / ``residual_z``: the airframe's lag behind the target (what the
    feed-forward cannot remove).
    """

    lag_xy: float
    lag_z: float
    accel_xy: float
    accel_z: float
    jerk_xy: float
    jerk_z: float
    residual_xy: float
    residual_z: float

    @staticmethod
    def of(p: GuidedLimits) -> AutopilotResponse:
        accel_z = min(p.accel_up, p.accel_down)
        if p.shape_setpoint:
            lag_xy, lag_z = p.accel_xy / p.jerk_xy, accel_z / p.jerk_z
            jerk_xy, jerk_z = p.jerk_xy, p.jerk_z
        else:
            lag_xy, lag_z = 1.0 / p.vel_p_xy, 1.0 / p.vel_p_z
            jerk_xy = jerk_z = math.inf
        # ArduCopter's throttle closes its own acceleration loop (PSC_ACCZ_P/I): about
        # half a vertical demand arrives at once, the rest through the integrator, over
        # ~1/PSC_ACCZ_I (identified: 0.57 at once, the rest over ~0.9 s at I = 1).
        residual_z = p.tau_z + (0.5 / p.accz_i if p.accz_i > 0 else 0.0)
        return AutopilotResponse(
            lag_xy, lag_z, p.accel_xy, accel_z, jerk_xy, jerk_z, p.tau_xy, residual_z
        )


def phase_margin(k1: float, residual_s: float, delay_s: float) -> float:
    """Phase margin (degrees) of k1·e^{−sT} / (s (τ_r s + 1)).

    T = ``delay_s``, τ_r = ``residual_s`` (s), k1 in 1/s."""
    # |L(jω)| = k1 / (ω √(1 + ω²τ²)) = 1  ⇔  τ² ω⁴ + ω² − k1² = 0
    t2 = residual_s * residual_s
    w2 = k1 * k1 if t2 == 0.0 else (math.sqrt(1.0 + 4.0 * t2 * k1 * k1) - 1.0) / (2.0 * t2)
    wc = math.sqrt(w2)
    return math.degrees(math.pi / 2 - math.atan(wc * residual_s) - wc * delay_s)


def step1_gain(
    residual_s: float, delay_s: float, margin_deg: float = 60.0, k1_max: float = K1_MAX
) -> float:
    """The largest k1 ≤ ``k1_max`` (1/s) whose phase margin is at least ``margin_deg``."""
    if phase_margin(k1_max, residual_s, delay_s) >= margin_deg:
        return k1_max
    lo, hi = 0.0, k1_max  # the margin falls as k1 grows
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if phase_margin(mid, residual_s, delay_s) >= margin_deg:
            lo = mid
        else:
            hi = mid
    return lo


def autopilot_gains(
    autopilot: GuidedLimits,
    *,
    delay_s: float = 0.0,
    control_period_s: float = 0.02,
    margin_deg: float = 60.0,
    vel_noise_mps: float = EKF_VEL_NOISE,
    base: Gains | None = None,
) -> Gains:
    """Gains for the law flying through ``autopilot``'s guided velocity control.

    ``delay_s``: the latency (s) of the position the law is given, the step-1 loop's
    delay: the telemetry's where the law takes the autopilot's position as it comes, 0
    where an estimator carries it to the loop time (:mod:`shared.control.estimator`);
    ``control_period_s``: the law's period (half of it is hold delay); ``vel_noise_mps``:
    the measured velocity's white noise σ per axis (m/s): the observer's boundary layer is
    at least four of it, so that noise alone stays inside the layer, where the correction
    is linear (a super-twisting step driven by noise beyond the layer rang the observer →
    feed-forward → jerk-limited autopilot loop: 9 cm RMS, 0.7 m peaks, with 3 cm/s noise),
    and k1 at most :data:`FF_NOISE_MAX` over it;
    ``base``: the gains the rest is taken from (default :class:`Gains`).
    """
    g = base or Gains()
    r = AutopilotResponse.of(autopilot)
    hold = 0.5 * control_period_s
    k1 = step1_gain(r.residual_xy + hold, delay_s, margin_deg)
    k1_z = step1_gain(r.residual_z + hold, delay_s, margin_deg)
    if vel_noise_mps > 0.0:
        k1 = min(k1, FF_NOISE_MAX / vel_noise_mps)
        k1_z = min(k1_z, FF_NOISE_MAX / vel_noise_mps)
    return replace(
        g,
        k1=k1,
        k1_z=k1_z,
        k2=0.0,
        feedforward=True,
        tau_v=r.lag_xy,
        tau_chi=r.lag_xy,
        # The vertical lag is taken as the horizontal one, not its own A/J (0.2 s stock):
        # ArduCopter's throttle loop adds a lag of its own (residual_z), and with 0.2 s
        # the observer's model ran ahead of the vertical response (default show through
        # the model, 6 m/s wind: 14.7 cm against 6.6 cm).
        tau_gamma=r.lag_xy,
        accel_xy=r.accel_xy,
        accel_z=r.accel_z,
        jerk_xy=r.jerk_xy,
        jerk_z=r.jerk_z,
        # No delay model in the velocity-channel observer: through the autopilot's shaped
        # response (jerk-limited, its own loop closing step 2) the command the delayed
        # velocity answers is no better a model input than the current one, and with it
        # the law tracked worse (default show through the model, 6 m/s wind, fixes and
        # velocity 40 ms late at 20 Hz: 3.6 cm with a 65 ms model delay, 2.7 cm without).
        delay_s=0.0,
        boundary=max(g.boundary, 4.0 * vel_noise_mps),
        L_vel=min(g.L_vel, L_VEL_AUTOPILOT),
    )


def noisy_velocity_gains(g: Gains, vel_noise_mps: float) -> Gains:
    """``g`` for a velocity measured with white noise σ ``vel_noise_mps`` (m/s per axis):
    step 2 left to the vehicle's own velocity loop (``k2 = 0``, the acceleration as a
    feed-forward), no observer delay model, the boundary layer at least four σ.

    Step 2's feedback k2·(ū − V) through the nominal lag puts k2·τ·σ_v of white velocity
    into every setpoint: with 3 cm/s (rtk) 23 % of the multirotor's command steps changed
    by more than max_accel·dt (default show, 6 m/s wind); handed to the vehicle's loop,
    none did, at 4.0 cm against 3.7 cm tracking."""
    return replace(
        g,
        k2=0.0,
        feedforward=True,
        delay_s=0.0,
        boundary=max(g.boundary, 4.0 * vel_noise_mps),
    )
