"""A small, real parameter set per flavour, and the typed view the vehicle reads.

Every value travels as MAV_PARAM_TYPE_REAL32 (identical bytes under PX4's
bytewise and ArduPilot's C-cast encodings). ArduPilot keeps some values in cm
or cm/s as the real firmware does; :class:`Tuning` converts to SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.autopilot_modes import Flavour

__all__ = ["ParamRange", "ParamStore", "Tuning", "default_params", "param_ranges"]

MAV_PARAM_TYPE_REAL32 = 9

# (name, default) in the order PARAM_REQUEST_LIST reports them.
_PX4: tuple[tuple[str, float], ...] = (
    ("MIS_TAKEOFF_ALT", 2.5),
    ("MPC_XY_VEL_MAX", 12.0),
    ("MPC_Z_VEL_MAX_UP", 3.0),
    ("MPC_Z_VEL_MAX_DN", 1.5),
    ("MPC_LAND_SPEED", 0.7),
    ("MPC_XY_CRUISE", 5.0),
    ("MPC_TKO_SPEED", 1.5),
    ("MPC_ACC_HOR", 3.0),  # the auto modes' limits (not applied to OFFBOARD setpoints)
    ("MPC_ACC_UP_MAX", 4.0),
    ("MPC_ACC_DOWN_MAX", 3.0),
    ("RTL_RETURN_ALT", 30.0),
    ("COM_OF_LOSS_T", 1.0),
    ("COM_OBL_RC_ACT", 0.0),
    ("COM_DISARM_LAND", 2.0),
    ("COM_DISARM_PRFLT", 10.0),
    ("BAT1_CAPACITY", 5000.0),
    ("BAT1_N_CELLS", 4.0),
    ("MAV_SYS_ID", 1.0),
    ("SIM_SP_LAND_T", 10.0),
)
_APM: tuple[tuple[str, float], ...] = (
    ("PILOT_TKOFF_ALT", 250.0),
    ("WPNAV_SPEED", 1200.0),
    ("WPNAV_SPEED_UP", 300.0),
    ("WPNAV_SPEED_DN", 150.0),
    ("LAND_SPEED", 50.0),
    ("LAND_SPEED_HIGH", 150.0),
    ("RTL_ALT", 3000.0),
    ("RTL_SPEED", 500.0),
    ("GUID_TIMEOUT", 3.0),
    ("DISARM_DELAY", 10.0),
    ("BATT_CAPACITY", 5000.0),
    ("BATT_LOW_VOLT", 14.0),
    ("SYSID_THISMAV", 1.0),
    ("FENCE_ENABLE", 0.0),
    ("ARMING_CHECK", 1.0),  # bitmask, 1 = all checks (ArduCopter's default)
    ("FS_GCS_ENABLE", 0.0),  # GCS failsafe: 0 off, 1 RTL, 5 land (others: RTL or land)
    ("FS_GCS_TIMEOUT", 5.0),
    ("MAV_GCS_SYSID", 255.0),  # the GCS whose heartbeats count (SYSID_MYGCS before 4.7)
    ("SIM_SP_LAND_T", 10.0),
)

# PX4 COM_OBL_RC_ACT (commander_params.yaml): the offboard-loss failsafe action.
OBL_POSCTL, OBL_ALTCTL, OBL_STABILIZED, OBL_RETURN, OBL_LAND, OBL_HOLD = 0, 1, 2, 3, 4, 5
OBL_TERMINATE, OBL_DISARM = 6, 7


@dataclass(frozen=True)
class ParamRange:
    """A parameter's documented range (inclusive, in the parameter's own units) and
    whether it is an integer (an enum, bitmask or count carried as REAL32)."""

    lo: float = -math.inf
    hi: float = math.inf
    integer: bool = False

    def admits(self, value: float) -> bool:
        if not math.isfinite(value) or not self.lo <= value <= self.hi:
            return False
        return not self.integer or value == int(value)


_INT = ParamRange(0, 2**24, integer=True)
# The ranges the autopilots' parameter references give (PX4 *_params.yaml; the ArduCopter
# parameter list), where they give one; the SIM_ ones are this SITL's own.
_PX4_RANGES: dict[str, ParamRange] = {
    "MIS_TAKEOFF_ALT": ParamRange(0.0),
    "MPC_XY_VEL_MAX": ParamRange(0.0, 20.0),
    "MPC_Z_VEL_MAX_UP": ParamRange(0.5, 8.0),
    "MPC_Z_VEL_MAX_DN": ParamRange(0.5, 4.0),
    "MPC_LAND_SPEED": ParamRange(0.6),
    "MPC_XY_CRUISE": ParamRange(3.0, 20.0),
    "MPC_TKO_SPEED": ParamRange(1.0, 5.0),
    "MPC_ACC_HOR": ParamRange(2.0, 15.0),
    "MPC_ACC_UP_MAX": ParamRange(2.0, 15.0),
    "MPC_ACC_DOWN_MAX": ParamRange(2.0, 15.0),
    "RTL_RETURN_ALT": ParamRange(0.0, 150.0),
    "COM_OF_LOSS_T": ParamRange(0.0, 60.0),
    "COM_OBL_RC_ACT": ParamRange(0, 7, integer=True),
    "BAT1_CAPACITY": ParamRange(-1.0, 100000.0),
    "BAT1_N_CELLS": ParamRange(1, 16, integer=True),
    "MAV_SYS_ID": ParamRange(1, 250, integer=True),
    "SIM_SP_LAND_T": ParamRange(0.0),
}
_APM_RANGES: dict[str, ParamRange] = {
    "PILOT_TKOFF_ALT": ParamRange(0.0, 1000.0),
    "WPNAV_SPEED": ParamRange(10.0, 2000.0),
    "WPNAV_SPEED_UP": ParamRange(10.0, 1000.0),
    "WPNAV_SPEED_DN": ParamRange(10.0, 500.0),
    "LAND_SPEED": ParamRange(30.0, 200.0),
    "LAND_SPEED_HIGH": ParamRange(0.0, 2500.0),
    "RTL_ALT": ParamRange(30.0, 300000.0),
    "RTL_SPEED": ParamRange(0.0, 2000.0),
    "GUID_TIMEOUT": ParamRange(0.1, 5.0),
    "DISARM_DELAY": ParamRange(0, 127, integer=True),
    "SYSID_THISMAV": ParamRange(1, 255, integer=True),
    "FENCE_ENABLE": ParamRange(0, 1, integer=True),
    "ARMING_CHECK": _INT,
    "FS_GCS_ENABLE": ParamRange(0, 7, integer=True),
    "FS_GCS_TIMEOUT": ParamRange(2.0, 120.0),
    "MAV_GCS_SYSID": ParamRange(1, 255, integer=True),
    "SIM_SP_LAND_T": ParamRange(0.0),
}


def param_ranges(flavour: Flavour) -> dict[str, ParamRange]:
    """The flavour's documented ranges; a parameter missing here takes any finite value."""
    return _PX4_RANGES if flavour is Flavour.PX4 else _APM_RANGES


def default_params(flavour: Flavour, sysid: int) -> dict[str, float]:
    table = _PX4 if flavour is Flavour.PX4 else _APM
    out = dict(table)
    out["MAV_SYS_ID" if flavour is Flavour.PX4 else "SYSID_THISMAV"] = float(sysid)
    return out


class ParamStore:
    """Named float parameters with a stable index (PARAM_VALUE.param_index)."""

    def __init__(
        self, values: dict[str, float], ranges: dict[str, ParamRange] | None = None
    ) -> None:
        self._names = list(values)
        self._values = dict(values)
        self._ranges = ranges or {}

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def get(self, name: str) -> float:
        return self._values[name]

    def index(self, name: str) -> int:
        return self._names.index(name)

    def by_index(self, i: int) -> tuple[str, float] | None:
        if 0 <= i < len(self._names):
            name = self._names[i]
            return name, self._values[name]
        return None

    def admits(self, name: str, value: float) -> bool:
        """Whether ``value`` is finite and inside ``name``'s documented range."""
        r = self._ranges.get(name)
        return r.admits(value) if r is not None else math.isfinite(value)

    def range(self, name: str) -> ParamRange | None:
        return self._ranges.get(name)

    def set(self, name: str, value: float) -> bool:
        """Set an existing parameter; False (and no change) for unknown names and for
        values outside the parameter's range."""
        if name not in self._values or not self.admits(name, value):
            return False
        self._values[name] = float(value)
        return True

    def items(self) -> list[tuple[str, float]]:
        return [(n, self._values[n]) for n in self._names]


@dataclass(frozen=True)
class Tuning:
    """SI values the vehicle behaviour reads from the parameters (m, m/s, s, mAh)."""

    takeoff_alt: float
    xy_vel_max: float
    up_vel_max: float
    down_vel_max: float
    land_speed: float
    land_speed_high: float
    cruise: float
    takeoff_speed: float
    rtl_alt: float
    setpoint_timeout: float
    setpoint_land_after: float
    disarm_after_land: float
    disarm_preflight: float
    capacity_mah: float
    setpoint_loss_action: int = OBL_POSCTL  # PX4 COM_OBL_RC_ACT (ArduCopter: BRAKE, then land)
    arming_checks: bool = True  # ArduPilot ARMING_CHECK != 0 (PX4: always)
    fence_enabled: bool = False  # ArduPilot FENCE_ENABLE
    gcs_failsafe: int = 0  # ArduPilot FS_GCS_ENABLE
    gcs_timeout: float = 5.0  # ArduPilot FS_GCS_TIMEOUT [s]
    gcs_sysid: int = -1  # ArduPilot MAV_GCS_SYSID (-1: none, PX4)

    @staticmethod
    def from_params(flavour: Flavour, p: ParamStore) -> Tuning:
        if flavour is Flavour.PX4:
            return Tuning(
                takeoff_alt=p.get("MIS_TAKEOFF_ALT"),
                xy_vel_max=p.get("MPC_XY_VEL_MAX"),
                up_vel_max=p.get("MPC_Z_VEL_MAX_UP"),
                down_vel_max=p.get("MPC_Z_VEL_MAX_DN"),
                land_speed=p.get("MPC_LAND_SPEED"),
                land_speed_high=p.get("MPC_Z_VEL_MAX_DN"),
                cruise=p.get("MPC_XY_CRUISE"),
                takeoff_speed=p.get("MPC_TKO_SPEED"),
                rtl_alt=p.get("RTL_RETURN_ALT"),
                setpoint_timeout=p.get("COM_OF_LOSS_T"),
                setpoint_land_after=p.get("SIM_SP_LAND_T"),
                disarm_after_land=p.get("COM_DISARM_LAND"),
                disarm_preflight=p.get("COM_DISARM_PRFLT"),
                capacity_mah=p.get("BAT1_CAPACITY"),
                setpoint_loss_action=int(p.get("COM_OBL_RC_ACT")),
            )
        return Tuning(
            takeoff_alt=p.get("PILOT_TKOFF_ALT") / 100.0,
            xy_vel_max=p.get("WPNAV_SPEED") / 100.0,
            up_vel_max=p.get("WPNAV_SPEED_UP") / 100.0,
            down_vel_max=p.get("WPNAV_SPEED_DN") / 100.0,
            land_speed=p.get("LAND_SPEED") / 100.0,
            # ArduCopter: LAND_SPEED_HIGH 0 uses WPNAV_SPEED_DN, RTL_SPEED 0 uses WPNAV_SPEED.
            land_speed_high=(p.get("LAND_SPEED_HIGH") or p.get("WPNAV_SPEED_DN")) / 100.0,
            cruise=(p.get("RTL_SPEED") or p.get("WPNAV_SPEED")) / 100.0,
            takeoff_speed=p.get("WPNAV_SPEED_UP") / 100.0 * 0.5,
            rtl_alt=p.get("RTL_ALT") / 100.0,
            setpoint_timeout=p.get("GUID_TIMEOUT"),
            setpoint_land_after=p.get("SIM_SP_LAND_T"),
            disarm_after_land=1.0,
            disarm_preflight=p.get("DISARM_DELAY"),
            capacity_mah=p.get("BATT_CAPACITY"),
            arming_checks=p.get("ARMING_CHECK") != 0,
            fence_enabled=p.get("FENCE_ENABLE") != 0,
            gcs_failsafe=int(p.get("FS_GCS_ENABLE")),
            gcs_timeout=p.get("FS_GCS_TIMEOUT"),
            gcs_sysid=int(p.get("MAV_GCS_SYSID")),
        )
