"""A small, real parameter set per flavour, and the typed view the vehicle reads.

Every value travels as MAV_PARAM_TYPE_REAL32 (identical bytes under PX4's
bytewise and ArduPilot's C-cast encodings). ArduPilot keeps some values in cm
or cm/s as the real firmware does; :class:`Tuning` converts to SI.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim.sitl.modes import Flavour

__all__ = ["ParamStore", "Tuning", "default_params"]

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
    ("SIM_SP_LAND_T", 10.0),
)


def default_params(flavour: Flavour, sysid: int) -> dict[str, float]:
    table = _PX4 if flavour is Flavour.PX4 else _APM
    out = dict(table)
    out["MAV_SYS_ID" if flavour is Flavour.PX4 else "SYSID_THISMAV"] = float(sysid)
    return out


class ParamStore:
    """Named float parameters with a stable index (PARAM_VALUE.param_index)."""

    def __init__(self, values: dict[str, float]) -> None:
        self._names = list(values)
        self._values = dict(values)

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

    def set(self, name: str, value: float) -> bool:
        """Set an existing parameter; False (and no change) for unknown names."""
        if name not in self._values:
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
            )
        return Tuning(
            takeoff_alt=p.get("PILOT_TKOFF_ALT") / 100.0,
            xy_vel_max=p.get("WPNAV_SPEED") / 100.0,
            up_vel_max=p.get("WPNAV_SPEED_UP") / 100.0,
            down_vel_max=p.get("WPNAV_SPEED_DN") / 100.0,
            land_speed=p.get("LAND_SPEED") / 100.0,
            land_speed_high=p.get("LAND_SPEED_HIGH") / 100.0,
            cruise=p.get("RTL_SPEED") / 100.0,
            takeoff_speed=p.get("WPNAV_SPEED_UP") / 100.0 * 0.5,
            rtl_alt=p.get("RTL_ALT") / 100.0,
            setpoint_timeout=p.get("GUID_TIMEOUT"),
            setpoint_land_after=p.get("SIM_SP_LAND_T"),
            disarm_after_land=1.0,
            disarm_preflight=p.get("DISARM_DELAY"),
            capacity_mah=p.get("BATT_CAPACITY"),
        )
