"""Parameters that change what the vehicle does, and the ranges they take.

- PX4 COM_OBL_RC_ACT picks the setpoint-loss failsafe: 3 Return, 4 Land, 5 Hold (held, no
  landing after it), 7 Disarm; 0-2 (stick modes, no sticks here) hold, then land.
- ArduPilot FENCE_ENABLE drives SYS_STATUS's geofence "enabled" bit (present and healthy
  either way, as AC_Fence reports a configured but disabled fence); ARMING_CHECK is there
  (1 = all, so MAVProxy does not warn "Arming checks disabled"), 0 skips the battery check.
- ArduCopter refuses (FAILED) a takeoff to a new height once in the air; a resend of the
  same takeoff (a lost ack) stays ACCEPTED.
- A PARAM_SET outside the documented range is refused as a bad PARAM_SET is: PX4 with a
  STATUSTEXT and no PARAM_VALUE, ArduPilot with no PARAM_VALUE; nothing changes.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from shared.mavlink_dialect import mav
from sim.sitl import Flavour, FleetConfig, Mode, SimFleet
from tests.sim.sitl.helpers import Connect, one_vehicle
from tests.sim.sitl.stepped import VEL_YAW, airborne, cmd, fleet, offboard, run, send, sp
from tests.support.sitl_client import Client

NAN = math.nan
ACCEPTED, DENIED, FAILED = 0, 2, 4
REAL32 = mav.MAV_PARAM_TYPE_REAL32
GEOFENCE = mav.MAV_SYS_STATUS_GEOFENCE


def lose_setpoints(f: SimFleet) -> None:
    """Fly offboard for 0.5 s, then stop sending (COM_OF_LOSS_T 0.5 s)."""
    offboard(f)
    for _ in range(10):
        send(f, sp(1, VEL_YAW, vx=1.0))
        run(f, 0.05)
    assert f.vehicles[0].mode is Mode.GUIDED
    run(f, 0.7)


@pytest.mark.parametrize(
    ("action", "expected"), [(3, Mode.RTL), (4, Mode.LAND), (5, Mode.HOLD), (0, Mode.HOLD)]
)
def test_px4_offboard_loss_action_follows_com_obl_rc_act(action: int, expected: Mode) -> None:
    f = fleet(params={"COM_OF_LOSS_T": 0.5, "SIM_SP_LAND_T": 2.0, "COM_OBL_RC_ACT": action})
    v = airborne(f)
    lose_setpoints(f)
    assert v.mode is expected
    assert v.failsafe.startswith("setpoint timeout")
    run(f, 3.0)  # past SIM_SP_LAND_T: only the stick-mode fallback (0) lands after holding
    assert v.mode is (Mode.LAND if action == 0 else expected)


def test_px4_offboard_loss_disarm_action_cuts_the_motors() -> None:
    f = fleet(params={"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 7})
    v = airborne(f)
    lose_setpoints(f)
    assert not v.armed
    run(f, 2.0)
    assert f.positions()[0, 2] == 0.0  # fell


def test_ardupilot_takeoff_to_a_new_height_in_the_air_fails() -> None:
    f = fleet(Flavour.ARDUPILOT)
    v = f.vehicles[0]
    assert send(f, cmd(400, 1)) == ACCEPTED
    assert send(f, cmd(22, 0, 0, 0, 0, 0, 0, 5.0)) == ACCEPTED
    run(f, 1.0)
    assert 0.2 < f.positions()[0, 2] < 4.0  # climbing
    assert send(f, cmd(22, 0, 0, 0, 0, 0, 0, 5.0)) == ACCEPTED  # a resend: same answer
    assert send(f, cmd(22, 0, 0, 0, 0, 0, 0, 8.0)) == FAILED
    run(f, 6.0)
    assert f.positions()[0, 2] == pytest.approx(5.0, abs=0.15)
    assert v.mode is Mode.GUIDED


def _sys_status(f: SimFleet) -> Any:
    """The vehicle's SYS_STATUS as a GCS decodes it (packed, then parsed by pymavlink)."""
    msg = f.vehicles[0].build(mav.MAVLINK_MSG_ID_SYS_STATUS)
    assert msg is not None
    return mav.MAVLink(None).decode(bytearray(msg.pack(mav.MAVLink(None, 1, 1))))


@pytest.mark.parametrize("fence", [0.0, 1.0])
def test_ardupilot_fence_bit_follows_fence_enable(fence: float) -> None:
    m = _sys_status(fleet(Flavour.ARDUPILOT, params={"FENCE_ENABLE": fence}))
    assert m.onboard_control_sensors_present & GEOFENCE
    assert m.onboard_control_sensors_health & GEOFENCE  # no "fence breach" in MAVProxy
    assert bool(m.onboard_control_sensors_enabled & GEOFENCE) is bool(fence)


def test_ardupilot_arming_check_zero_skips_the_battery_check() -> None:
    for checks, result in ((1.0, FAILED), (0.0, ACCEPTED)):
        f = fleet(Flavour.ARDUPILOT, params={"ARMING_CHECK": checks})
        f.vehicles[0].battery.soc = 0.10
        assert send(f, cmd(400, 1)) == result


async def _param_set(c: Client, name: str, value: float) -> None:
    c.inbox.clear()
    c.send(mav.MAVLink_param_set_message(1, 1, name.encode(), value, REAL32))


@pytest.mark.network
@pytest.mark.timeout(60)
async def test_px4_refuses_out_of_range_param_sets(connect: Connect) -> None:
    cfg = one_vehicle(Flavour.PX4)
    async with SimFleet(cfg) as f:
        v = f.vehicles[0]
        c = await connect(f)
        for name, bad in (("MIS_TAKEOFF_ALT", -5.0), ("COM_OF_LOSS_T", -5.0),
                          ("COM_OBL_RC_ACT", 9.0), ("COM_OBL_RC_ACT", 3.5)):  # fmt: skip
            await _param_set(c, name, bad)
            st = await c.recv("STATUSTEXT")
            assert st.text.startswith(f"[pm] param out of range: {name}")
            await c.none("PARAM_VALUE", 0.3, lambda m, n=name: m.param_id == n)
        assert v.params.get("MIS_TAKEOFF_ALT") == 2.5
        assert v.tuning.setpoint_timeout == 1.0
        # The auditor's case: NaN takeoff after the refused write still climbs to 2.5 m.
        assert await c.command(400, 1) == ACCEPTED
        assert await c.command(22, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
        await _param_set(c, "COM_OBL_RC_ACT", 4.0)  # in range: taken and echoed
        pv = await c.recv("PARAM_VALUE", where=lambda m: m.param_id == "COM_OBL_RC_ACT")
        assert pv.param_value == 4.0
        assert v.tuning.setpoint_loss_action == 4


@pytest.mark.network
@pytest.mark.timeout(60)
async def test_ardupilot_ignores_out_of_range_param_sets(connect: Connect) -> None:
    cfg = FleetConfig(ideal=True, n=1, flavour=Flavour.ARDUPILOT, base_port=0, gcs_base_port=0)
    async with SimFleet(cfg) as f:
        c = await connect(f)
        await _param_set(c, "PILOT_TKOFF_ALT", -500.0)
        await c.none("PARAM_VALUE", 0.3, lambda m: m.param_id == "PILOT_TKOFF_ALT")
        await _param_set(c, "FENCE_ENABLE", 1.0)
        pv = await c.recv("PARAM_VALUE", where=lambda m: m.param_id == "FENCE_ENABLE")
        assert pv.param_value == 1.0
        assert f.vehicles[0].params.get("PILOT_TKOFF_ALT") == 250.0


def test_px4_takeoff_with_zero_mis_takeoff_alt_is_denied() -> None:
    f = fleet(params={"MIS_TAKEOFF_ALT": 0.0})
    assert send(f, cmd(400, 1)) == ACCEPTED
    assert send(f, cmd(22, 0, 0, 0, NAN, NAN, NAN, NAN)) == DENIED
