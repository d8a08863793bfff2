"""A model of the autopilots' guided velocity response, vectorised over the fleet.

Arrays are (N, 3), local frame x = north, y = east, z = up; SI units (m, m/s, m/s², m/s³, s).
:class:`AutopilotModel` takes, per control step, a velocity setpoint, optionally an acceleration
feed-forward and a position target (the three fields of SET_POSITION_TARGET_LOCAL_NED), and the
air velocity at each drone; :class:`AutopilotPlant` wraps it in :class:`sim.physics.plant.Plant`'s
interface for the rehearsal and the SITL. Parameters come from the autopilot's own parameter set
(:meth:`AutopilotParams.from_params`).

ArduCopter (GUIDED, flavour ``"arducopter"``), per inner step h:

1. **Target shaping.** The setpoint is not flown directly: a kinematic target (position p_t,
   velocity v_d, acceleration a_d) is steered towards it. The velocity error v_sp − v_d asks for
   an acceleration through a square-root controller whose linear gain is k_a = J/A (jerk limit
   over acceleration limit) and whose curvature is the jerk limit, so that a large error is met
   at the acceleration limit and closed without overshoot; that correction is limited to A
   (horizontally as a vector, WPNAV_ACCEL; vertically WPNAV_ACCEL_Z), the acceleration
   feed-forward a_ff is added on top (not limited: GUIDED passes it through), and a_d may move
   towards the result by at most J·h per step (PSC_JERK_XY, PSC_JERK_Z). v_d integrates a_d and
   p_t integrates v_d. Between two messages the autopilot also advances the setpoint itself by
   a_ff (v_sp + a_ff·(t − t_msg)). A step of Δv therefore takes A/J + Δv/A to fly (3 m/s at
   2.5 m/s², 5 m/s³: 1.7 s), a ramp without feed-forward lags by about A/J + (slope/A)·(1/k_a),
   and a sine beyond A/ω saturates into a triangle.
   With a position target (the ``position`` mode) the kinematic target chases the given
   (p, v, a) instead: a square-root position correction (gain J/(2A), acceleration-limited,
   at most the speed limits) is added to the velocity, then shaped as above.
2. **Position and velocity loops.** The vehicle tracks the kinematic target, not the setpoint:
   v_t = v_d + K_p·(p_t − p) (PSC_POSXY_P, PSC_POSZ_P). The position target is kept in velocity
   mode too (unless GUID_OPTIONS' "do not stabilise position" bit is set), so a velocity lost to
   a gust or to drag is flown back as position. Horizontally a PID on the velocity error
   (PSC_VELXY_P/I/D, the error low-passed at PSC_VELXY_FLTE, the derivative at PSC_VELXY_FLTD,
   the integral limited to PSC_VELXY_IMAX) gives a_cmd = a_d + PID; vertically PSC_VELZ_P (and
   PSC_VELZ_I) do, and the throttle's acceleration loop (PSC_ACCZ_*) makes the vehicle follow it.
   The horizontal demand is limited by the lean angle (g·tan ANGLE_MAX).
3. **Airframe.** The acceleration the vehicle achieves follows a_cmd through a first-order lag
   (``tau_xy``: the attitude controller's input shaping and rate loops; ``tau_z``: the throttle's
   acceleration loop and the motors), identified on the real SITL (docs/autopilot-response.md);
   wind acts as a drag force c_d (W − V), which the integrators and the position loop take out.

PX4 (OFFBOARD, flavour ``"px4"``): a trajectory setpoint from offboard goes straight to the PID
position controller; no jerk-limited trajectory generator sits in between (that is used for the
auto and manual modes, with MPC_ACC_HOR, MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX, MPC_JERK_AUTO), and
there is no hidden position target in velocity mode. Modelled: v_t = v_sp (+ MPC_XY_P /
MPC_Z_P times the position error in position mode), a_cmd = a_ff + PID(v_t − v) with
MPC_XY_VEL_P/I/D_ACC and MPC_Z_VEL_P/I/D_ACC, the horizontal demand limited by MPC_TILTMAX_AIR,
the vertical one by the thrust left above / below hover (MPC_THR_MAX, MPC_THR_MIN over
MPC_THR_HOVER), the setpoint limited to MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP / _DN; the same airframe
lags. The MPC_ACC_* and MPC_JERK_* values are read and kept in the parameters (``accel_xy`` …)
but not applied, ``shape_setpoint`` being False. That is PX4's documented behaviour, not a
measurement: no PX4 binary was flown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shared.control.autopilot import (
    ARDUCOPTER_PARAM_NAMES,
    PX4_PARAM_NAMES,
    AutopilotParams,
    G,
)
from shared.control.types import Command, FleetState
from shared.frames import F64

__all__ = [
    "ARDUCOPTER_PARAM_NAMES",
    "PX4_PARAM_NAMES",
    "AutopilotModel",
    "AutopilotParams",
    "AutopilotPlant",
]

GROUND_Z = 0.0


def _sqrt_controller(err: F64, k: float, second: float, h: float) -> F64:
    """ArduPilot's square-root controller on a scalar per drone (N,): linear k·e near zero,
    √(2·second·(|e| − second/(2k²))) beyond second/k², and never more than |e|/h."""
    mag = np.abs(err)
    lin = second / (k * k)
    out = np.where(mag > lin, np.sqrt(2.0 * second * np.maximum(mag - 0.5 * lin, 0.0)), k * mag)
    np.minimum(out, mag / h, out=out)
    return np.copysign(out, err)


def _sqrt_controller_xy(err: F64, k: float, second: float, h: float) -> F64:
    """:func:`_sqrt_controller` on the horizontal error vector (N, 2), its direction kept."""
    mag = np.hypot(err[:, 0], err[:, 1])
    scale = _sqrt_controller(mag, k, second, h) / np.maximum(mag, 1e-12)
    return err * scale[:, None]


def _limit_xy(v: F64, lim: float | F64) -> None:
    """Limit the length of each row of ``v`` (N, 2) to ``lim``, in place."""
    mag = np.hypot(v[:, 0], v[:, 1])
    k = np.minimum(1.0, lim / np.maximum(mag, 1e-12))
    v *= k[:, None]


def _lowpass_alpha(hz: float, h: float) -> float:
    return 1.0 if hz <= 0 else h / (h + 1.0 / (2 * math.pi * hz))


@dataclass
class AutopilotModel:
    """The autopilot and airframe of N vehicles (module docstring); ``pos``/``vel`` are the
    true state (N, 3), ``accel`` the achieved thrust acceleration, ``vel_des``/``acc_des``/
    ``pos_des`` the kinematic target (m, m/s, m/s²)."""

    params: AutopilotParams
    pos0: F64
    vel0: F64 | None = None
    substeps: int = 2
    pos: F64 = field(init=False)
    vel: F64 = field(init=False)

    def __post_init__(self) -> None:
        self.pos = np.array(self.pos0, dtype=np.float64).reshape(-1, 3)
        self.n = self.pos.shape[0]
        z = np.zeros((self.n, 3))
        self.vel = (
            z.copy() if self.vel0 is None else np.array(self.vel0, dtype=np.float64).reshape(-1, 3)
        )
        self.vel_des = self.vel.copy()
        self.acc_des = z.copy()
        self.pos_des = self.pos.copy()
        self.accel = z.copy()
        self.acc_cmd = z.copy()
        self.integ = z.copy()
        self._err_f = z.copy()
        self._derr_f = z.copy()
        self._acc_i = np.zeros(self.n)
        self._first = True

    def reset(self, mask: np.ndarray) -> None:
        """Re-initialise the drones of ``mask`` (N,) to their current state at rest in the
        controller (a landed drone: targets on itself, integrators cleared)."""
        for a in (self.acc_des, self.accel, self.integ, self._err_f, self._derr_f, self._acc_i):
            a[mask] = 0.0
        self.vel_des[mask] = self.vel[mask]
        self.pos_des[mask] = self.pos[mask]

    def step(
        self,
        dt: float,
        vel_sp: F64,
        acc_ff: F64 | None = None,
        pos_sp: F64 | None = None,
        wind: F64 | None = None,
        contact: bool = False,
    ) -> None:
        """Advance ``dt`` s holding the setpoint (each (N, 3) or None); ``wind`` (N, 3) m/s is
        the air velocity at each drone (None: still air). ``contact``: keep z ≥ 0."""
        p = self.params
        h = dt / self.substeps
        vsp = np.asarray(vel_sp, dtype=np.float64)
        aff = None if acc_ff is None else np.asarray(acc_ff, dtype=np.float64)
        psp = None if pos_sp is None else np.array(pos_sp, dtype=np.float64)
        w = np.zeros((self.n, 3)) if wind is None else np.asarray(wind, dtype=np.float64)
        a_e = _lowpass_alpha(p.vel_flt_hz, h)
        a_d = _lowpass_alpha(p.vel_d_flt_hz, h)
        ax_lag = 1.0 - math.exp(-h / p.tau_xy)
        az_lag = 1.0 - math.exp(-h / p.tau_z)
        a_tilt = G * math.tan(p.tilt_max)
        # ArduPilot's PSC_ACCZ gains act on cm/s² and give throttle ×0.001, hover at
        # MOT_THST_HOVER: thrust acceleration per m/s² of error is 0.1·g/hover times the gain.
        kt = 0.1 * G / p.hover_throttle
        kt_p = kt * p.accz_p
        for i in range(self.substeps):
            # The autopilot advances the setpoint by its own feed-forward between messages.
            if aff is not None and i:
                vsp = vsp + aff * h
                if psp is not None:
                    psp += vsp * h
            self._shape(h, vsp, aff, psp)
            # Position and velocity loops on the kinematic target.
            vt = self.vel_des.copy()
            if p.hold_position or psp is not None:
                e_p = self.pos_des - self.pos
                vt[:, :2] += p.pos_p_xy * e_p[:, :2]
                vt[:, 2] += p.pos_p_z * e_p[:, 2]
            err = vt - self.vel
            prev = self._err_f.copy()
            self._err_f += a_e * (err - self._err_f)
            if self._first:
                prev[:] = self._err_f
                self._first = False
            self._derr_f += a_d * ((self._err_f - prev) / h - self._derr_f)
            cmd = self.acc_des.copy()
            cmd[:, :2] += p.vel_p_xy * self._err_f[:, :2] + p.vel_d_xy * self._derr_f[:, :2]
            cmd[:, 2] += p.vel_p_z * self._err_f[:, 2] + p.vel_d_z * self._derr_f[:, 2]
            cmd += self.integ
            # Horizontal demand limited by the lean angle, vertical by the thrust.
            sat_xy = np.hypot(cmd[:, 0], cmd[:, 1]) > a_tilt
            _limit_xy(cmd[:, :2], a_tilt)
            sat_z = (cmd[:, 2] > p.thrust_up) | (cmd[:, 2] < -p.thrust_down)
            np.clip(cmd[:, 2], -p.thrust_down, p.thrust_up, out=cmd[:, 2])
            # Integrators (anti-windup: frozen while the demand is limited).
            di = np.empty_like(cmd)
            di[:, :2] = np.where(sat_xy[:, None], 0.0, p.vel_i_xy * h * self._err_f[:, :2])
            di[:, 2] = np.where(sat_z, 0.0, p.vel_i_z * h * self._err_f[:, 2])
            self.integ += di
            _limit_xy(self.integ[:, :2], p.vel_imax_xy)
            self.acc_cmd = cmd
            # Airframe: the achieved acceleration lags the demand; drag c_d (W − V) on top.
            self.accel[:, :2] += ax_lag * (cmd[:, :2] - self.accel[:, :2])
            drag = p.drag * (w - self.vel)
            if kt_p > 0.0:
                # Throttle's acceleration PI around the net vertical acceleration, solved for its
                # steady part (u = Kt (P e + I), e = a_cmd − u − d), the motors lagging it.
                u_t = (kt_p * (cmd[:, 2] - drag[:, 2]) + kt * self._acc_i) / (1.0 + kt_p)
                self.accel[:, 2] += az_lag * (u_t - self.accel[:, 2])
                e_a = cmd[:, 2] - self.accel[:, 2] - drag[:, 2]
                self._acc_i += np.where(sat_z, 0.0, p.accz_i * h * e_a)
            else:
                self.accel[:, 2] += az_lag * (cmd[:, 2] - self.accel[:, 2])
            dv = self.accel + drag
            self.pos += h * self.vel + 0.5 * h * h * dv
            self.vel += h * dv
            if contact:
                self._contact(vsp)

    def _shape(self, h: float, vsp: F64, aff: F64 | None, psp: F64 | None) -> None:
        """Move the kinematic target (pos_des, vel_des, acc_des) one inner step."""
        p = self.params
        if not p.shape_setpoint:
            # PX4 offboard: the setpoint is the target (velocity limited), no shaping.
            self.vel_des[:] = vsp
            _limit_xy(self.vel_des[:, :2], p.speed_xy)
            np.clip(self.vel_des[:, 2], -p.speed_down, p.speed_up, out=self.vel_des[:, 2])
            self.acc_des[:] = 0.0 if aff is None else aff
            self.pos_des[:] = self.pos if psp is None else psp
            return
        target_v = np.array(vsp, dtype=np.float64)
        if psp is not None:
            # Position mode: a square-root position correction (gain J/(2A)) on top of v_sp.
            e = psp - self.pos_des
            corr_xy = _sqrt_controller_xy(e[:, :2], 0.5 * p.jerk_xy / p.accel_xy, p.accel_xy, h)
            _limit_xy(corr_xy, p.speed_xy)
            target_v[:, :2] += corr_xy
            kz = 0.5 * p.jerk_z / p.accel_up
            corr_z = _sqrt_controller(e[:, 2], kz, p.accel_up, h)
            target_v[:, 2] += np.clip(corr_z, -p.speed_down, p.speed_up)
        ev = target_v - self.vel_des
        a_t = np.empty_like(ev)
        a_t[:, :2] = _sqrt_controller_xy(ev[:, :2], p.jerk_xy / p.accel_xy, p.jerk_xy, h)
        _limit_xy(a_t[:, :2], p.accel_xy)
        kz_up, kz_dn = p.jerk_z / p.accel_up, p.jerk_z / p.accel_down
        a_t[:, 2] = _sqrt_controller(ev[:, 2], kz_up, p.jerk_z, h)
        if kz_dn != kz_up:  # the gain follows the sign of the error
            down = _sqrt_controller(ev[:, 2], kz_dn, p.jerk_z, h)
            a_t[:, 2] = np.where(ev[:, 2] > 0, a_t[:, 2], down)
        np.clip(a_t[:, 2], -p.accel_down, p.accel_up, out=a_t[:, 2])
        if aff is not None:
            a_t += aff
        # Jerk limit: the target acceleration moves by at most J·h per step.
        da = a_t - self.acc_des
        _limit_xy(da[:, :2], p.jerk_xy * h)
        np.clip(da[:, 2], -p.jerk_z * h, p.jerk_z * h, out=da[:, 2])
        a_old = self.acc_des.copy()
        self.acc_des += da
        self.pos_des += h * self.vel_des + 0.25 * h * h * (a_old + self.acc_des)
        self.vel_des += 0.5 * h * (a_old + self.acc_des)

    def _contact(self, vsp: F64) -> None:
        below = self.pos[:, 2] <= GROUND_Z
        if not below.any():
            return
        self.pos[below, 2] = GROUND_Z
        self.vel[below, 2] = np.maximum(self.vel[below, 2], 0.0)
        landed = below & ~(vsp[:, 2] > 0.05)
        if landed.any():
            self.vel[landed] = 0.0
            self.reset(landed)


@dataclass
class AutopilotPlant:
    """:class:`sim.physics.plant.Plant` for a fleet flying through an autopilot's guided mode.

    Reads ``command.velocity()``, ``command.accel`` and ``command.position``; ``wind`` is the
    air velocity at each drone (N, 3) m/s. Drones on the ground sit still (no drag, targets on
    themselves) until a climb is commanded, as :class:`sim.physics.plant.MultirotorPlant`'s do.
    """

    pos: F64
    params: AutopilotParams = field(default_factory=AutopilotParams)

    def __post_init__(self) -> None:
        self.model = AutopilotModel(self.params, self.pos, substeps=2)
        self.n = self.model.n
        self._ground = self.model.pos[:, 2] <= GROUND_Z + 1e-9

    @property
    def on_ground(self) -> np.ndarray:
        return self._ground

    def state(self, copy: bool = True) -> FleetState:
        m = self.model
        if not copy:
            return FleetState(pos=m.pos, vel=m.vel, on_ground=self._ground)
        return FleetState(pos=m.pos.copy(), vel=m.vel.copy(), on_ground=self._ground.copy())

    def step(self, dt: float, command: Command, wind: F64, substeps: int = 2) -> None:
        """Advance ``dt`` s holding ``command``; ``substeps`` inner steps (the shaping's step)."""
        m = self.model
        m.substeps = substeps
        # On the ground no drag acts (the pad holds the drone).
        w = np.asarray(wind, dtype=np.float64)
        if self._ground.any():
            w = np.where(self._ground[:, None], m.vel, w)
        m.step(dt, command.velocity(), command.accel, command.position, w, contact=True)
        below = m.pos[:, 2] <= GROUND_Z + 1e-9
        self._ground = below & ~(command.velocity()[:, 2] > 0.05)
        if self._ground.any():
            m.vel[self._ground] = 0.0
            m.reset(self._ground)
