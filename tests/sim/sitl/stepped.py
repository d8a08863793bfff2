"""A SITL fleet stepped by hand, no sockets: build it, hand a vehicle typed messages, run it.

Simulated time only (:meth:`SimFleet.step`), so these tests take no wall time to wait.
"""

from __future__ import annotations

import math

import pytest

from sim.sitl import Flavour, FleetConfig, SimFleet, Vehicle
from sim.sitl.inbound import CommandIn, SetpointIn

NAN = math.nan
VEL_YAW = 0x9C7  # velocity + yaw, as MAVSDK sends


def fleet(flavour: Flavour = Flavour.PX4, n: int = 1, **kw: object) -> SimFleet:
    """``n`` ideal vehicles on free ports; ``kw`` are other :class:`FleetConfig` fields."""
    return SimFleet(
        FleetConfig(ideal=True, n=n, flavour=flavour, base_port=0, gcs_base_port=0, **kw)
    )  # type: ignore[arg-type]


def cmd(command: int, *p: float, target: int = 1) -> CommandIn:
    """COMMAND_LONG ``command`` from a GCS (255/190) to system ``target``; missing params 0."""
    params = (*p, *([0.0] * (7 - len(p))))
    return CommandIn(255, 190, target, 1, command, params, 0, False, 0)  # type: ignore[arg-type]


def sp(
    frame: int, mask: int, x: float = 0, y: float = 0, z: float = 0,
    vx: float = 0, vy: float = 0, vz: float = 0, yaw: float = 0, is_global: bool = False,
) -> SetpointIn:  # fmt: skip
    """SET_POSITION_TARGET_LOCAL_NED (or _GLOBAL_INT) in ``frame`` with ``type_mask`` ``mask``."""
    return SetpointIn(255, 190, 1, 1, is_global, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, 0)


def send(f: SimFleet, msg: object, i: int = 0) -> int | None:
    """Hand a message to vehicle i; the COMMAND_ACK result when there is one."""
    replies = f.vehicles[i].handle(msg, 0, f.sim_time)  # type: ignore[arg-type]
    for r in replies:
        if r.message.get_type() == "COMMAND_ACK":
            return int(r.message.result)  # type: ignore[attr-defined]
    return None


def run(f: SimFleet, seconds: float) -> None:
    """Step the fleet through ``seconds`` of simulated time."""
    for _ in range(round(seconds / f.dt)):
        f.step()


def airborne(f: SimFleet, alt: float = 2.5) -> Vehicle:
    """Arm vehicle 0, take off at the default height and check it hovers at ``alt`` m."""
    v = f.vehicles[0]
    assert send(f, cmd(400, 1)) == 0
    assert send(f, cmd(22, 0, 0, 0, NAN, NAN, NAN, NAN)) == 0
    run(f, 4.0)
    assert f.positions()[0, 2] == pytest.approx(alt, abs=0.15)
    return v


def offboard(f: SimFleet) -> None:
    """One velocity setpoint, then OFFBOARD (PX4); ArduCopter flies GUIDED already."""
    send(f, sp(1, VEL_YAW))
    assert send(f, cmd(176, 1, 6, 0)) == 0 if f.vehicles[0].flavour is Flavour.PX4 else True
