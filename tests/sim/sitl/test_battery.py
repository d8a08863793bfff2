"""The pack's capacity is the autopilot's parameter (PX4 BAT1_CAPACITY, ArduPilot
BATT_CAPACITY, mAh), so a small pack rehearses the low-battery failsafe.

``skyform sim --param BAT1_CAPACITY=150`` flies a 150 mAh pack, not the 5000 mAh default
(which would leave 96 % after the same flight). The fleet is stepped by hand (no sockets).
"""

from __future__ import annotations

import dataclasses

import pytest

from sim.sitl import Flavour, Mode, SimFleet
from sim.sitl.cli import build_config
from sim.sitl.inbound import ParamIn
from skyform.cli import build_parser
from tests.sim.sitl.stepped import airborne, cmd, fleet, run, send

ACCEPTED, TEMPORARILY_REJECTED, FAILED = 0, 1, 4
CRITICAL = 5  # MAV_STATE_CRITICAL


def _from_cli(*argv: str) -> SimFleet:
    """The fleet ``skyform sim ARGV`` would run, on OS-chosen ports."""
    cfg = build_config(build_parser().parse_args(["sim", *argv]))
    return SimFleet(dataclasses.replace(cfg, base_port=0, gcs_base_port=0))


def test_bat1_capacity_from_the_command_line_sizes_the_pack() -> None:
    """Coulomb counting: what the model draws over time, over the parameter's capacity."""
    small = _from_cli("--param", "BAT1_CAPACITY=150")
    big = _from_cli()
    for f in (small, big):
        airborne(f)
    b = small.vehicles[0].battery
    assert b.capacity_mah == 150.0
    assert big.vehicles[0].battery.capacity_mah == 5000.0
    drawn_mah = b.consumed_mah
    for _ in range(250):  # 10 s of hover
        small.step()
        big.step()
        assert b.current > 10.0  # hovering draws ~14 A
        drawn_mah += b.current * small.dt / 3.6  # A·s → mAh
    assert b.consumed_mah == pytest.approx(drawn_mah)
    assert b.soc == pytest.approx(1.0 - b.consumed_mah / 150.0)
    assert b.soc < 0.65  # 14 s in the air on 150 mAh
    assert big.vehicles[0].battery.soc > 0.98  # the same flight on 5000 mAh
    assert small.vehicles[0].snapshot().remaining == b.soc  # SYS_STATUS / BATTERY_STATUS


@pytest.mark.parametrize(
    ("flavour", "param", "refused"),
    [
        (Flavour.PX4, "BAT1_CAPACITY", TEMPORARILY_REJECTED),
        (Flavour.ARDUPILOT, "BATT_CAPACITY", FAILED),
    ],
)
def test_a_small_pack_runs_the_battery_failsafe(flavour: Flavour, param: str, refused: int) -> None:
    """Below 5 % in the air → LAND (HEARTBEAT CRITICAL), touchdown, auto-disarm; and the
    drained pack (< 15 %) refuses the next arm."""
    f = fleet(flavour, params={param: 150.0})
    v = f.vehicles[0]
    if flavour is Flavour.PX4:
        airborne(f)
    else:
        assert send(f, cmd(400, 1)) == ACCEPTED
        assert send(f, cmd(22, 0, 0, 0, 0, 0, 0, 2.5)) == ACCEPTED
        run(f, 4.0)
    t = 0.0
    while v.battery.soc >= 0.05:
        assert v.mode is not Mode.LAND
        assert not v.failsafe
        run(f, 0.2)
        t += 0.2
        assert t < 60.0, "150 mAh at ~14 A lasts ~37 s"
    run(f, 0.2)
    assert v.mode is Mode.LAND
    assert v.failsafe == "battery"
    assert v.snapshot().system_status == CRITICAL
    run(f, 10.0)  # down from 2.5 m, then the landed auto-disarm
    assert f.positions()[0, 2] == pytest.approx(0.0, abs=0.01)
    assert not v.armed
    assert send(f, cmd(400, 1)) == refused


def test_a_param_set_resizes_the_pack_and_unknown_capacity_flies_the_default() -> None:
    f = fleet()
    v = f.vehicles[0]
    v.handle(ParamIn(255, 190, 1, 1, "set", "BAT1_CAPACITY", -1, 150.0), 0, 0.0)
    assert v.battery.capacity_mah == 150.0
    # PX4's -1 is "capacity unknown" (the firmware estimates from the voltage): the default
    # pack flies, nothing divides by it.
    v.handle(ParamIn(255, 190, 1, 1, "set", "BAT1_CAPACITY", -1, -1.0), 0, 0.0)
    assert v.params.get("BAT1_CAPACITY") == -1.0
    assert v.battery.capacity_mah == 5000.0
    airborne(f)
    assert 0.99 < v.battery.soc < 1.0
