"""An autopilot's guided/offboard parameter set, in SI, from its own parameter names.

The parameters that shape how ArduCopter (GUIDED) and PX4 (OFFBOARD) answer a velocity
setpoint: acceleration and jerk limits of the target, speed limits, the position and
velocity loops' gains, the lean and thrust limits. :meth:`AutopilotParams.from_params`
reads them as the autopilot reports them (PARAM_VALUE: ArduPilot's cm/s, cm/s² and
centidegrees; PX4's m/s and degrees). The model that flies them is
:mod:`sim.physics.autopilot_model`; the law designed against them :mod:`shared.control.design`.
Pure: no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

__all__ = ["ARDUCOPTER_PARAM_NAMES", "PX4_PARAM_NAMES", "AutopilotParams", "G"]

G = 9.80665  # m/s²

ARDUCOPTER_PARAM_NAMES = (
    "WPNAV_ACCEL", "WPNAV_ACCEL_Z", "PSC_JERK_XY", "PSC_JERK_Z", "WPNAV_SPEED", "WPNAV_SPEED_UP",
    "WPNAV_SPEED_DN", "PSC_POSXY_P", "PSC_VELXY_P", "PSC_VELXY_I", "PSC_VELXY_D", "PSC_VELXY_IMAX",
    "PSC_VELXY_FLTE", "PSC_VELXY_FLTD", "PSC_POSZ_P", "PSC_VELZ_P", "PSC_VELZ_I", "PSC_ACCZ_P",
    "PSC_ACCZ_I", "MOT_THST_HOVER", "ANGLE_MAX", "GUID_OPTIONS",
)  # fmt: skip
PX4_PARAM_NAMES = (
    "MPC_ACC_HOR", "MPC_ACC_UP_MAX", "MPC_ACC_DOWN_MAX", "MPC_JERK_AUTO", "MPC_XY_VEL_MAX",
    "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC",
    "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC",
    "MPC_Z_VEL_D_ACC", "MPC_TILTMAX_AIR", "MPC_THR_HOVER", "MPC_THR_MIN", "MPC_THR_MAX",
)  # fmt: skip

# GUID_OPTIONS bit: do not stabilise the horizontal position in velocity control.
_GUID_NO_POS_XY = 1 << 4


@dataclass(frozen=True)
class AutopilotParams:
    """The model's parameters, SI: m/s, m/s², m/s³, gains in 1/s (position), 1/s, 1/s², -, s.

    ``accel_xy`` / ``accel_up`` / ``accel_down`` and ``jerk_xy`` / ``jerk_z`` limit the target
    shaping (``shape_setpoint``); ``speed_*`` limit the position correction (ArduCopter) or the
    setpoint (PX4); ``pos_p_*``, ``vel_p_*``, ``vel_i_*``, ``vel_d_xy`` are the loops' gains;
    ``vel_imax_xy`` the integral's limit; ``vel_flt_hz`` / ``vel_d_flt_hz`` the error and
    derivative low-passes (0: none); ``tilt_max`` (rad) limits the horizontal demand,
    ``thrust_up`` / ``thrust_down`` the vertical one (m/s²); ``tau_xy`` / ``tau_z`` the airframe
    lags; ``drag`` c_d (1/s) as in :class:`sim.physics.plant.MultirotorParams`; ``hold_position``:
    the kinematic position target is tracked in velocity mode too.
    Defaults: ArduCopter 4.7-dev's stock values on its SITL quad.
    """

    flavour: str = "arducopter"
    accel_xy: float = 2.5
    accel_up: float = 1.0
    accel_down: float = 1.0
    jerk_xy: float = 5.0
    jerk_z: float = 5.0
    speed_xy: float = 10.0
    speed_up: float = 2.5
    speed_down: float = 1.5
    pos_p_xy: float = 1.0
    pos_p_z: float = 1.0
    vel_p_xy: float = 2.0
    vel_i_xy: float = 1.0
    vel_d_xy: float = 0.25
    vel_imax_xy: float = 10.0
    vel_flt_hz: float = 5.0
    vel_d_flt_hz: float = 5.0
    vel_p_z: float = 5.0
    vel_i_z: float = 0.0
    vel_d_z: float = 0.0
    accz_p: float = 0.5
    accz_i: float = 1.0
    hover_throttle: float = 0.36
    tilt_max: float = math.radians(30.0)
    thrust_up: float = 2 * G
    thrust_down: float = G
    tau_xy: float = 0.1
    tau_z: float = 0.03
    drag: float = 0.15
    shape_setpoint: bool = True
    hold_position: bool = True

    @classmethod
    def from_params(
        cls, params: Mapping[str, float], flavour: str = "arducopter"
    ) -> AutopilotParams:
        """Parameters from the autopilot's names and values (ArduPilot's cm/s, cm/s², cdeg and
        PX4's deg converted); names absent keep their defaults. ``flavour``: ``arducopter`` or
        ``px4``."""
        p = dict(params)

        def get(name: str, default: float, scale: float = 1.0) -> float:
            return float(p[name]) * scale if name in p else default

        if flavour == "arducopter":
            d = cls()
            cm = 0.01
            opts = int(get("GUID_OPTIONS", 0.0))
            return replace(
                d,
                accel_xy=get("WPNAV_ACCEL", d.accel_xy, cm),
                accel_up=get("WPNAV_ACCEL_Z", d.accel_up, cm),
                accel_down=get("WPNAV_ACCEL_Z", d.accel_down, cm),
                jerk_xy=get("PSC_JERK_XY", d.jerk_xy),
                jerk_z=get("PSC_JERK_Z", d.jerk_z),
                speed_xy=get("WPNAV_SPEED", d.speed_xy, cm),
                speed_up=get("WPNAV_SPEED_UP", d.speed_up, cm),
                speed_down=abs(get("WPNAV_SPEED_DN", d.speed_down, cm)),
                pos_p_xy=get("PSC_POSXY_P", d.pos_p_xy),
                pos_p_z=get("PSC_POSZ_P", d.pos_p_z),
                vel_p_xy=get("PSC_VELXY_P", d.vel_p_xy),
                vel_i_xy=get("PSC_VELXY_I", d.vel_i_xy),
                vel_d_xy=get("PSC_VELXY_D", d.vel_d_xy),
                vel_imax_xy=get("PSC_VELXY_IMAX", d.vel_imax_xy, cm),
                vel_flt_hz=get("PSC_VELXY_FLTE", d.vel_flt_hz),
                vel_d_flt_hz=get("PSC_VELXY_FLTD", d.vel_d_flt_hz),
                vel_p_z=get("PSC_VELZ_P", d.vel_p_z),
                vel_i_z=get("PSC_VELZ_I", d.vel_i_z),
                accz_p=get("PSC_ACCZ_P", d.accz_p),
                accz_i=get("PSC_ACCZ_I", d.accz_i),
                hover_throttle=get("MOT_THST_HOVER", d.hover_throttle),
                tilt_max=math.radians(get("ANGLE_MAX", math.degrees(d.tilt_max), cm)),
                hold_position=not opts & _GUID_NO_POS_XY,
            )
        if flavour == "px4":
            hover = get("MPC_THR_HOVER", 0.5)
            return cls(
                flavour="px4",
                accel_xy=get("MPC_ACC_HOR", 3.0),
                accel_up=get("MPC_ACC_UP_MAX", 4.0),
                accel_down=get("MPC_ACC_DOWN_MAX", 3.0),
                jerk_xy=get("MPC_JERK_AUTO", 4.0),
                jerk_z=get("MPC_JERK_AUTO", 4.0),
                speed_xy=get("MPC_XY_VEL_MAX", 12.0),
                speed_up=get("MPC_Z_VEL_MAX_UP", 3.0),
                speed_down=get("MPC_Z_VEL_MAX_DN", 1.5),
                pos_p_xy=get("MPC_XY_P", 0.95),
                pos_p_z=get("MPC_Z_P", 1.0),
                vel_p_xy=get("MPC_XY_VEL_P_ACC", 1.8),
                vel_i_xy=get("MPC_XY_VEL_I_ACC", 0.4),
                vel_d_xy=get("MPC_XY_VEL_D_ACC", 0.2),
                vel_imax_xy=G,
                vel_flt_hz=0.0,
                vel_d_flt_hz=0.0,
                vel_p_z=get("MPC_Z_VEL_P_ACC", 4.0),
                vel_i_z=get("MPC_Z_VEL_I_ACC", 2.0),
                vel_d_z=get("MPC_Z_VEL_D_ACC", 0.0),
                accz_p=0.0,
                accz_i=0.0,
                tilt_max=math.radians(get("MPC_TILTMAX_AIR", 45.0)),
                thrust_up=G * (get("MPC_THR_MAX", 1.0) / hover - 1.0),
                thrust_down=G * (1.0 - get("MPC_THR_MIN", 0.12) / hover),
                shape_setpoint=False,
                hold_position=False,
            )
        raise ValueError(f"unknown autopilot flavour {flavour!r}: expected 'arducopter' or 'px4'")


# The guided/offboard limits a show needs, per flavour: parameter → (what it bounds, its
# scale to SI). Kinds: "speed_xy", "speed_up", "speed_down" [m/s], "accel_xy",
# "accel_up", "accel_down" [m/s²] (an "accel_z" bounds both), "jerk_xy", "jerk_z" [m/s³].
LIMIT_PARAMS: dict[str, dict[str, tuple[str, float]]] = {
    "arducopter": {
        "WPNAV_SPEED": ("speed_xy", 0.01),
        "WPNAV_SPEED_UP": ("speed_up", 0.01),
        "WPNAV_SPEED_DN": ("speed_down", 0.01),
        "WPNAV_ACCEL": ("accel_xy", 0.01),
        "WPNAV_ACCEL_Z": ("accel_z", 0.01),
        "PSC_JERK_XY": ("jerk_xy", 1.0),
        "PSC_JERK_Z": ("jerk_z", 1.0),
    },
    "px4": {
        "MPC_XY_VEL_MAX": ("speed_xy", 1.0),
        "MPC_Z_VEL_MAX_UP": ("speed_up", 1.0),
        "MPC_Z_VEL_MAX_DN": ("speed_down", 1.0),
        "MPC_ACC_HOR": ("accel_xy", 1.0),
        "MPC_ACC_UP_MAX": ("accel_up", 1.0),
        "MPC_ACC_DOWN_MAX": ("accel_down", 1.0),
        "MPC_JERK_AUTO": ("jerk_xy", 1.0),
        "MPC_JERK_MAX": ("jerk_z", 1.0),
    },
}

# The limit kinds each flavour applies to a guided/offboard velocity setpoint. ArduCopter
# shapes it with all of them (WPNAV_*, PSC_JERK_*: docs/autopilot-response.md). PX4 hands an
# OFFBOARD setpoint to its position controller, which limits the velocity (MPC_XY_VEL_MAX,
# MPC_Z_VEL_MAX_UP / _DN); MPC_ACC_* and MPC_JERK_* bound the trajectory generator of its
# auto and manual modes only (PX4's parameter reference; PX4-Autopilot issue 19101).
APPLIED_IN_GUIDED: dict[str, frozenset[str]] = {
    "arducopter": frozenset(
        ("speed_xy", "speed_up", "speed_down", "accel_xy", "accel_z", "jerk_xy", "jerk_z")
    ),
    "px4": frozenset(("speed_xy", "speed_up", "speed_down")),
}

_STOCK = {
    "arducopter": {
        "WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
        "WPNAV_ACCEL": 250.0, "WPNAV_ACCEL_Z": 100.0, "PSC_JERK_XY": 5.0, "PSC_JERK_Z": 5.0,
    },
    "px4": {
        "MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
        "MPC_ACC_HOR": 3.0, "MPC_ACC_UP_MAX": 4.0, "MPC_ACC_DOWN_MAX": 3.0,
        "MPC_JERK_AUTO": 4.0, "MPC_JERK_MAX": 8.0,
    },
}  # fmt: skip


def show_limit(kind: str, max_speed_xy: float, max_speed_up: float, max_speed_down: float,
               max_accel: float) -> float | None:  # fmt: skip
    """The show's limit [SI] for a limit kind of :data:`LIMIT_PARAMS` (None: jerk, which a
    show does not state)."""
    return {
        "speed_xy": max_speed_xy,
        "speed_up": max_speed_up,
        "speed_down": max_speed_down,
        "accel_xy": max_accel,
        "accel_up": max_accel,
        "accel_down": max_accel,
        "accel_z": max_accel,
    }.get(kind)


def raised_for_show(
    params: Mapping[str, float],
    flavour: str,
    *,
    max_speed_xy: float,
    max_speed_up: float,
    max_speed_down: float,
    max_accel: float,
) -> dict[str, float]:
    """The limit parameters (the autopilot's own units) that fall below the show's limits,
    each raised to the show's: what ``skyform agent --set-limits`` sets before a show.
    ``params`` are the autopilot's values (absent: its stock ones)."""
    out: dict[str, float] = {}
    for name, (kind, scale) in LIMIT_PARAMS[flavour].items():
        if kind not in APPLIED_IN_GUIDED[flavour]:
            continue  # the autopilot does not apply it to a guided setpoint: left alone
        need = show_limit(kind, max_speed_xy, max_speed_up, max_speed_down, max_accel)
        have = float(params.get(name, _STOCK[flavour][name]))
        if need is not None and have * scale < need - 1e-9:
            out[name] = need / scale
    return out
