"""A simple LiPo discharge model: current from what the vehicle does, voltage from charge."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["DEFAULT_CAPACITY_MAH", "Battery", "pack_capacity"]

DEFAULT_CAPACITY_MAH = 5000.0


def pack_capacity(param_mah: float) -> float:
    """The simulated pack's capacity [mAh] for a BAT1_CAPACITY (PX4) / BATT_CAPACITY
    (ArduPilot) value: that value; one ≤ 0 (PX4's -1 "unknown", ArduPilot's 0 "not set",
    where the firmware estimates from the voltage alone) flies the default pack."""
    return param_mah if param_mah > 0.0 else DEFAULT_CAPACITY_MAH


@dataclass
class Battery:
    """State of charge ``soc`` (0..1), current [A], consumed [mAh] of a ``cells``-S pack.

    ``capacity_mah`` may change while flying (a PARAM_SET): what is left then drains at the
    new capacity's rate (``soc`` is not re-derived from ``consumed_mah``)."""

    capacity_mah: float = DEFAULT_CAPACITY_MAH
    cells: int = 4
    soc: float = 1.0
    current: float = 0.0
    consumed_mah: float = 0.0

    def step(
        self,
        dt: float,
        armed: bool,
        on_ground: bool,
        vel: tuple[float, float, float],
        acc: tuple[float, float, float],
    ) -> None:
        """Draw for ``dt`` s: idle electronics, spinning on the ground, or hover plus motion."""
        if not armed:
            current = 0.4
        elif on_ground:
            current = 2.0
        else:
            speed = math.sqrt(vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2])
            current = 14.0 + 0.6 * speed + 1.5 * abs(acc[2]) + 0.5 * math.hypot(acc[0], acc[1])
        self.current = current
        used = current * dt / 3.6  # A·s → mAh
        self.consumed_mah += used
        self.soc = max(0.0, self.soc - used / self.capacity_mah)

    @property
    def voltage(self) -> float:
        """Pack voltage [V]: a linear open-circuit curve 3.45–4.2 V/cell less a sag under load."""
        return (3.45 + 0.75 * self.soc - 0.004 * self.current) * self.cells
