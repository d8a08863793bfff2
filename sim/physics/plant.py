"""Plant models: what the vehicles do with the controller's (v_c, γ_c, χ_c).

Two plants, same interface, vectorised over the fleet (arrays (N,) / (N, 3)),
local frame x = north, y = east, z = up (m, m/s, rad):

* :class:`MultirotorPlant` (default for light shows): the autopilot's velocity
  loop — per-axis PI response to a velocity setpoint (proportional part a
  first-order lag τ, integral time T_i) with acceleration limits, as ArduCopter
  GUIDED / PX4 OFFBOARD velocity control behaves. Wind acts as a drag force
  ``c_d (W - V)`` on the airframe, i.e. through the velocity response; the
  integral term removes the steady error drag would leave (v = v_sp / (1 + τ c_d)
  without it: 92 % of the setpoint in still air).
* :class:`PaperPlant`: the design paper's six-state model (x, y, z, v, γ, χ)
  with actuator lags τ_v, τ_γ, τ_χ; wind adds to the kinematics as in the paper.

Both take the same disturbance input: the air velocity at each drone (N, 3),
and both keep drones on or above the ground (z ≥ 0, landed drones sit still).
They integrate with classical RK4 at a fixed inner step; the command is held
(zero-order hold) over :meth:`step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from shared.control.types import Command, FleetState
from shared.frames import F64, polar_from_velocity, velocity_from_polar, wrap_angle

__all__ = [
    "PLANTS",
    "PLANT_ALIASES",
    "MultirotorParams",
    "MultirotorPlant",
    "PaperParams",
    "PaperPlant",
    "Plant",
    "make_plant",
]

PLANTS = ("multirotor", "paper", "arducopter", "px4")
"""The plants :func:`make_plant` builds, by name."""

PLANT_ALIASES: dict[str, str] = {"seed": "paper"}
"""Deprecated plant names still accepted, and the name each stands for."""

GROUND_Z = 0.0


class Plant(Protocol):
    """What the rehearsal and the SITL need from a plant."""

    n: int

    def state(self, copy: bool = True) -> FleetState: ...

    def step(self, dt: float, command: Command, wind: F64, substeps: int = 2) -> None: ...

    @property
    def on_ground(self) -> np.ndarray: ...


@dataclass(frozen=True)
class MultirotorParams:
    """Autopilot velocity-loop model. Times in s, accelerations in m/s², drag in 1/s.

    ``integral_time`` T_i is the velocity PI's P/I ratio: ArduCopter's PSC_VELXY_P 2 /
    PSC_VELXY_I 1 and PX4's MPC_Z_VEL_P_ACC 4 / MPC_Z_VEL_I_ACC 2 are both 2 s (PX4's
    horizontal 1.8 / 0.4 is 4.5 s). ``math.inf`` turns the integral term off.
    """

    tau_xy: float = 0.35
    tau_z: float = 0.30
    integral_time: float = 2.0
    accel_max_xy: float = 6.0
    accel_max_z: float = 4.0
    drag: float = 0.25
    # 1/s, the autopilot's position loop on a position target (PSC_POSXY_P / MPC_XY_P 1):
    # v_sp + kp_pos·(p_target − p) is what its velocity loop then follows.
    kp_pos: float = 1.0


@dataclass(frozen=True)
class PaperParams:
    """The paper's actuator time constants (s)."""

    tau_v: float = 0.35
    tau_gamma: float = 0.30
    tau_chi: float = 0.30


def _scale(n: int, spread: F64 | None) -> F64:
    return np.ones(n) if spread is None else np.asarray(spread, dtype=np.float64).reshape(n)


def _clip_accel_flag_inplace(a: F64, a_xy: float, a_z: float) -> np.ndarray | None:
    """Limit each drone's horizontal acceleration norm to ``a_xy`` and its vertical one to
    ``a_z`` (m/s²), in place; the mask of the drones limited, or None when none is."""
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    axy2 = ax * ax + ay * ay
    sat_xy = axy2 > a_xy * a_xy
    sat = sat_xy | (np.abs(az) > a_z)
    if not sat.any():
        return None
    if sat_xy.any():
        k = np.minimum(1.0, a_xy / np.maximum(np.sqrt(axy2), 1e-12))
        ax *= k
        ay *= k
    np.maximum(az, -a_z, out=az)
    np.minimum(az, a_z, out=az)
    return sat


def _clip_accel_inplace(a: F64, a_xy: float, a_z: float) -> None:
    """:func:`_clip_accel_flag_inplace` without the mask, in fewer operations."""
    ax, ay, az = a[:, 0], a[:, 1], a[:, 2]
    axy2 = ax * ax
    axy2 += ay * ay
    if axy2.max(initial=0.0) > a_xy * a_xy:  # else every factor is exactly 1
        k = np.sqrt(axy2, out=axy2)
        np.maximum(k, 1e-12, out=k)
        np.divide(a_xy, k, out=k)
        np.minimum(k, 1.0, out=k)
        ax *= k
        ay *= k
    np.maximum(az, -a_z, out=az)
    np.minimum(az, a_z, out=az)


def rk4_linear_factors(c: F64 | float, h: float) -> tuple[F64, F64]:
    """Classical RK4 on dv/dt = a + c (w − v) (a, w held), in closed form.

    With k1 = a + c (w − v0) and q = c h, the four stages are k1 times
    1, 1 − q/2, 1 − q/2 + q²/4 and 1 − q + q²/2 − q³/4, so the step is
    ``v1 = v0 + P·k1`` and ``x1 = x0 + h v0 + Q·k1`` with the returned
    P = h (6 − 3q + q² − q³/4) / 6 and Q = h² (3 − q + q²/4) / 6: RK4 itself,
    not an approximation of it, at a fifth of the array operations.
    """
    q = np.asarray(c, dtype=np.float64) * h
    p_f: F64 = h * (6.0 - 3.0 * q + q * q - q * q * q / 4.0) / 6.0
    q_f: F64 = h * h * (3.0 - q + q * q / 4.0) / 6.0
    return p_f, q_f


@dataclass
class MultirotorPlant:
    """Fleet of multirotors under velocity control (see module docstring).

    ``tau_scale`` multiplies each drone's time constants (parameter spread).
    """

    pos: F64
    params: MultirotorParams = field(default_factory=MultirotorParams)
    tau_scale: F64 | None = None

    def __post_init__(self) -> None:
        # Column-major state: per-axis work runs over contiguous memory.
        self.pos = np.asfortranarray(np.array(self.pos, dtype=np.float64).reshape(-1, 3))
        self.n = self.pos.shape[0]
        self.vel = np.zeros((self.n, 3), order="F")
        self.integ = np.zeros((self.n, 3), order="F")
        self.accel = np.zeros((self.n, 3), order="F")
        s = _scale(self.n, self.tau_scale)
        p = self.params
        inv = np.empty((self.n, 3), order="F")
        inv[:, 0] = inv[:, 1] = 1 / (p.tau_xy * s)
        inv[:, 2] = 1 / (p.tau_z * s)
        self._inv_tau = inv
        self._tmp = np.empty((self.n, 3), order="F")
        self._tmp2 = np.empty((self.n, 3), order="F")
        self._ground = self.pos[:, 2] <= GROUND_Z + 1e-9

    @property
    def on_ground(self) -> np.ndarray:
        return self._ground

    def state(self, copy: bool = True) -> FleetState:
        """The true state; ``copy=False`` hands out the plant's own arrays, which the
        next :meth:`step` overwrites in place (for callers done with them by then)."""
        if not copy:
            return FleetState(pos=self.pos, vel=self.vel, on_ground=self._ground)
        return FleetState(
            pos=self.pos.copy(order="K"),
            vel=self.vel.copy(order="K"),
            on_ground=self._ground.copy(),
        )

    def step(self, dt: float, command: Command, wind: F64, substeps: int = 2) -> None:
        """Advance ``dt`` seconds holding the velocity setpoint from ``command``."""
        sp = command.velocity()
        target = command.position
        if target is None:
            self.step_velocity(dt, sp, wind, substeps, command.accel)
            return
        # A position target: the autopilot's position loop runs at its own (fast) rate,
        # so it is closed on every substep, not held over the control period.
        h = dt / substeps
        for _ in range(substeps):
            vel_sp = target - self.pos
            vel_sp *= self.params.kp_pos
            vel_sp += sp
            self.step_velocity(h, vel_sp, wind, 1, command.accel)

    def step_velocity(
        self, dt: float, vel_sp: F64, wind: F64, substeps: int = 2, accel_ff: F64 | None = None
    ) -> None:
        """Advance ``dt`` seconds holding a local-frame velocity setpoint (N, 3) and an
        optional acceleration feed-forward (N, 3) m/s², added to the velocity loop's
        output before its acceleration limits (as an autopilot adds one).

        ``pos``, ``vel`` and ``accel`` are updated in place.
        """
        p = self.params
        h = dt / substeps
        inv_ti = 0.0 if math.isinf(p.integral_time) else 1.0 / p.integral_time
        pf_air, qf_air = (float(x) for x in rk4_linear_factors(p.drag, h))
        pos, vel, tmp, tmp2 = self.pos, self.vel, self._tmp, self._tmp2
        for _ in range(substeps):
            a_cmd = np.subtract(vel_sp, vel, out=self.accel)
            a_cmd *= self._inv_tau
            if accel_ff is not None:
                a_cmd += accel_ff
            if inv_ti:
                # PI: a = e/τ + ∫ e/(τ T_i) dt, the integral stepped (Euler) with the substep.
                err = np.multiply(a_cmd, h * inv_ti, out=tmp2)
                a_cmd += self.integ
                sat = _clip_accel_flag_inplace(a_cmd, p.accel_max_xy, p.accel_max_z)
                if sat is not None:
                    # Anti-windup: the integrator only runs on drones whose command is not limited.
                    err[sat] = 0.0
                self.integ += err
            else:  # no I-term: the integrator stays at zero
                _clip_accel_inplace(a_cmd, p.accel_max_xy, p.accel_max_z)
            # RK4 of dv/dt = a_cmd + c (wind − v), c = drag in the air and 0 on the ground:
            # k1 = a_cmd + c (wind − v0);  x += h v0 + Q k1;  v += P k1 (rk4_linear_factors).
            k1 = np.subtract(wind, vel, out=tmp)
            if self._ground.any():
                c: F64 | float = np.where(self._ground[:, None], 0.0, p.drag)
                pf: F64 | float
                qf: F64 | float
                pf, qf = rk4_linear_factors(c, h)
                k1 *= c
                k1 += a_cmd
                pos += h * vel + qf * k1
                vel += pf * k1
            else:
                k1 *= p.drag
                k1 += a_cmd
                pos += np.multiply(vel, h, out=tmp2)
                pos += np.multiply(k1, qf_air, out=tmp2)
                k1 *= pf_air
                vel += k1
            self._contact(vel_sp)

    def _contact(self, vel_sp: F64) -> None:
        below = self.pos[:, 2] <= GROUND_Z
        if not below.any():
            if self._ground.any():
                self._ground = below
            return
        wants_up = vel_sp[:, 2] > 0.05
        landed = below & ~wants_up
        self.pos[below, 2] = GROUND_Z
        self.vel[below, 2] = np.maximum(self.vel[below, 2], 0.0)
        # A landed drone sits still: friction holds it and its integrator is reset.
        self.vel[landed] = 0.0
        self.integ[landed] = 0.0
        self._ground = landed


@dataclass
class PaperPlant:
    """The paper's point-mass model: state (x, y, z, v, γ, χ) per drone."""

    pos: F64
    params: PaperParams = field(default_factory=PaperParams)
    tau_scale: F64 | None = None

    def __post_init__(self) -> None:
        self.pos = np.array(self.pos, dtype=np.float64).reshape(-1, 3)
        self.n = self.pos.shape[0]
        self.v = np.zeros(self.n)
        self.gamma = np.zeros(self.n)
        self.chi = np.zeros(self.n)
        s = _scale(self.n, self.tau_scale)
        p = self.params
        self._tv, self._tg, self._tc = p.tau_v * s, p.tau_gamma * s, p.tau_chi * s
        self._ground = self.pos[:, 2] <= GROUND_Z + 1e-9
        self._wind = np.zeros((self.n, 3))

    @property
    def on_ground(self) -> np.ndarray:
        return self._ground

    @property
    def air_vel(self) -> F64:
        """The model's velocity state v·(cosγ cosχ, cosγ sinχ, sinγ) (m/s)."""
        vel: F64 = velocity_from_polar(self.v, self.gamma, self.chi)
        return vel

    @property
    def vel(self) -> F64:
        """Ground velocity (m/s): the velocity state plus the wind the drone is in."""
        air = np.where(self._ground[:, None], 0.0, 1.0)
        vel: F64 = self.air_vel + air * self._wind
        return vel

    def state(self, copy: bool = True) -> FleetState:
        """As in the paper, (v, γ, χ) are the vehicle's own states and the wind
        disturbs the position kinematics (estimated by the position observers);
        neighbours exchange ground velocities."""
        return FleetState(
            pos=self.pos.copy(), vel=self.vel, on_ground=self._ground.copy(), air_vel=self.air_vel
        )

    def step(self, dt: float, command: Command, wind: F64, substeps: int = 2) -> None:
        h = dt / substeps
        vc = command.speed
        gc, cc = command.gamma, command.chi
        self._wind = np.array(wind, dtype=np.float64)  # callers may reuse their buffer
        for _ in range(substeps):
            air = np.where(self._ground[:, None], 0.0, 1.0)

            def f(s: F64, air: F64 = air) -> F64:
                v, g, c = s[:, 3], s[:, 4], s[:, 5]
                d = np.empty_like(s)
                d[:, :3] = velocity_from_polar(v, g, c) + air * self._wind
                d[:, 3] = (vc - v) / self._tv
                d[:, 4] = wrap_angle(gc - g) / self._tg
                d[:, 5] = wrap_angle(cc - c) / self._tc
                return d

            s0 = np.column_stack((self.pos, self.v, self.gamma, self.chi))
            k1 = f(s0)
            k2 = f(s0 + 0.5 * h * k1)
            k3 = f(s0 + 0.5 * h * k2)
            k4 = f(s0 + h * k3)
            s1 = s0 + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            self.pos = s1[:, :3]
            self.v, self.gamma, self.chi = s1[:, 3], s1[:, 4], wrap_angle(s1[:, 5])
            self._contact(vc * np.sin(gc))

    def _contact(self, climb_cmd: F64) -> None:
        below = self.pos[:, 2] <= GROUND_Z
        self.pos[below, 2] = GROUND_Z
        landed = below & (climb_cmd <= 0.05)
        down = below & (self.gamma < 0)
        self.gamma[down] = 0.0
        self.v[landed] = 0.0
        self._ground = landed


def make_plant(
    kind: str, pos0: F64, tau_scale: F64 | None = None, params: dict[str, float] | None = None
) -> Plant:
    """Build a plant by name: ``multirotor`` (default), ``paper``, or an autopilot's guided
    response, ``arducopter`` or ``px4`` (:class:`sim.physics.autopilot_model.AutopilotPlant`: target
    shaping within the autopilot's acceleration and jerk limits, its position and velocity
    loops), whose ``params`` are the autopilot's own parameter names and values (ArduPilot's
    cm/s, cm/s² as the autopilot reports them; None: its stock set). ``tau_scale`` applies to
    ``multirotor`` and ``paper``; a name in :data:`PLANT_ALIASES` stands for its current
    name."""
    kind = PLANT_ALIASES.get(kind, kind)
    if kind == "multirotor":
        return MultirotorPlant(pos0, tau_scale=tau_scale)
    if kind == "paper":
        return PaperPlant(pos0, tau_scale=tau_scale)
    if kind in ("arducopter", "px4"):
        from sim.physics.autopilot_model import AutopilotParams, AutopilotPlant

        return AutopilotPlant(pos0, AutopilotParams.from_params(params or {}, kind))
    raise ValueError(
        f"unknown plant {kind!r}: expected 'multirotor', 'paper', 'arducopter' or 'px4'"
    )


def polar_state(state: FleetState) -> tuple[F64, F64, F64]:
    """(v, γ, χ) of a measured fleet state."""
    return polar_from_velocity(state.vel)
