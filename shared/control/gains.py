"""Controller gains and command limits (units in each field's comment)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from shared.frames import F64
from shared.show.model import ControllerOverrides, Limits

__all__ = ["CommandLimits", "Gains", "ObserverFn"]

ObserverFn = Literal["sgn", "sat", "tanh"]


@dataclass(frozen=True)
class Gains:
    """SMDO + DSC parameters.

    Observer gains follow the super-twisting rule from a bound L on the
    disturbance's rate of change: λ1 = 1.5·√L, λ2 = 1.1·L.
    """

    k1: float = 2.5  # 1/s, step 1: formation/pinning error → desired velocity
    # 1/s, step 1's vertical gain (None: k1): an autopilot's climb loop can lag its
    # horizontal one several times over (ArduCopter's throttle PID), and the margin of
    # each axis is its own (shared.control.design).
    k1_z: float | None = None
    # 1/s, step 2: velocity error → command. 0 (with ``feedforward``): the setpoint is ū
    # itself and the autopilot's own velocity loop closes step 2 at its own rate — for an
    # autopilot whose loop acts on an internal target, not on the measured velocity, so
    # that feedback through the measured V would fight it (ArduCopter's shaped target),
    # and whose measured velocity is noisy: V never enters the setpoint.
    k2: float = 6.0
    tau_f: float = 0.05  # s, DSC first-order filter (its own constant, not τ_v)
    tau_v: float = 0.35  # s, nominal speed lag (along the velocity)
    tau_gamma: float = 0.30  # s, nominal flight-path-angle lag (vertical cross-track)
    tau_chi: float = 0.35  # s, nominal course lag (horizontal cross-track)
    L_pos: float = 0.5  # m/s², bound on d/dt of the position-channel disturbance
    L_vel: float = 8.0  # m/s³, bound on d/dt of the velocity-channel disturbance
    observer: ObserverFn = "sat"
    boundary: float = 0.05  # boundary-layer width of sat/tanh (m or m/s): smoother commands
    hover_speed: float = 0.3  # m/s, below it γ and χ are not trusted (see docs)
    kp: float = 1.5  # 1/s, PD baseline position gain
    # control periods, time constant of a first-order filter on the velocity-channel
    # estimate ω̂_V entering step 2 (0: none); 4 is 0.08 s at 50 Hz, 0.16 s at 25 Hz.
    # The observer's loop (~2 Hz) rings into a limit cycle once the measurement lags
    # by a sample or two, the more the longer a period; the filter takes its loop gain
    # off there and passes the gusts it is for. See docs/control.md.
    tau_w_steps: float = 4.0
    # s, measurement delay the velocity-channel observer models (telemetry latency, plus
    # half the sample-and-hold period where fixes are held): its model rate uses the
    # command issued that long ago, the one the measured velocity answers (Smith-predictor
    # style). Rounded to whole control steps; 0: the measurement is taken as current.
    delay_s: float = 0.0
    # Nominal actuator model of the velocity-channel observer: "multirotor"
    # (first-order response of the velocity vector, as an autopilot's velocity
    # loop) or "paper" (the paper's lags on speed, flight-path angle and course).
    vehicle_model: Literal["multirotor", "paper"] = "multirotor"
    # How the command drives the autopilot. True: a velocity setpoint with the law's
    # acceleration as feed-forward (SET_POSITION_TARGET_LOCAL_NED velocity + acceleration,
    # which ArduCopter GUIDED and PX4 OFFBOARD both add to their own loop's output), so the
    # setpoint itself stays smooth; False: the acceleration is folded into the velocity
    # setpoint through the nominal lag, V_c = V + τ·a (the paper's form, for an autopilot
    # that takes no feed-forward).
    feedforward: bool = True
    # m/s², the autopilot's own acceleration limits on its velocity target (ArduCopter
    # WPNAV_ACCEL / WPNAV_ACCEL_Z, PX4 MPC_ACC_HOR / MPC_ACC_UP_MAX): the observer's model
    # saturates where the autopilot does (a limited response is no disturbance), and the
    # filtered virtual control ū is rate-limited to them (the law never plans faster than
    # the autopilot can follow). inf: no such limit.
    accel_xy: float = math.inf
    accel_z: float = math.inf
    # m/s³, the autopilot's jerk limits on that target's acceleration (ArduCopter
    # PSC_JERK_XY / PSC_JERK_Z): the observer's model moves its acceleration no faster,
    # so that the autopilot's slow response to a changed feed-forward is not read as a
    # disturbance either (that loop, observer → feed-forward → jerk-limited response →
    # observer, rings once the estimate is noisy). inf: no such limit.
    jerk_xy: float = math.inf
    jerk_z: float = math.inf

    @staticmethod
    def for_vehicle(model: Literal["multirotor", "paper"]) -> Gains:
        """Defaults for a vehicle class.

        On the paper's model the wind enters the position kinematics, so the
        position channels need the bound a gusty wind's rate needs (L_pos 4 m/s²),
        and a step-2 gain above 1/τ_v over-commands turns (the course must swing
        round before the speed can act): there k2 = 1/τ_v, pure feed-forward.
        """
        if model == "paper":
            g = Gains(vehicle_model="paper", L_pos=4.0)
            return replace(g, k2=1.0 / g.tau_v)
        return Gains()

    @property
    def k1_axes(self) -> float | F64:
        """Step 1's gain per axis (1/s): k1, or (k1, k1, k1_z) where the vertical differs."""
        if self.k1_z is None or self.k1_z == self.k1:
            return self.k1
        return np.array([self.k1, self.k1, self.k1_z])

    @property
    def lambda_pos(self) -> tuple[float, float]:
        return 1.5 * math.sqrt(self.L_pos), 1.1 * self.L_pos

    @property
    def lambda_vel(self) -> tuple[float, float]:
        return 1.5 * math.sqrt(self.L_vel), 1.1 * self.L_vel

    def with_overrides(self, o: ControllerOverrides | None) -> Gains:
        if o is None:
            return self
        changes = {k: v for k, v in o.model_dump().items() if v is not None}
        return replace(self, **changes)


@dataclass(frozen=True)
class CommandLimits:
    """What a command may ask for: m/s, m/s², derived from the show's limits."""

    max_speed_xy: float = 8.0
    max_speed_up: float = 4.0
    max_speed_down: float = 3.0
    max_accel: float = 4.0

    @staticmethod
    def from_show(limits: Limits) -> CommandLimits:
        return CommandLimits(
            max_speed_xy=limits.max_speed_xy,
            max_speed_up=limits.max_speed_up,
            max_speed_down=limits.max_speed_down,
            max_accel=limits.max_accel,
        )
