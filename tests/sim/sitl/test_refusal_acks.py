"""Refused commands are acked with the result each autopilot really sends (real loopback UDP).

PX4's commander answers a refused arm, disarm or mode change with TEMPORARILY_REJECTED
(Commander.cpp: ``arming_res == TRANSITION_DENIED`` / ``main_ret == TRANSITION_DENIED``).
ArduPilot answers FAILED (GCS_Common.cpp ``handle_command_component_arm_disarm``,
``_set_mode_common``; ArduCopter ``handle_MAV_CMD_NAV_TAKEOFF``, whose
``do_user_takeoff_U_m`` refuses a disarmed vehicle and a takeoff altitude at or below the
current one), DENIED only for DO_SET_MODE without CUSTOM_MODE_ENABLED, and it arms past its
checks with param2 = 2989 as well as 21196. MAVSDK tells these apart
(``Action.Result.COMMAND_DENIED`` vs ``FAILED``), as do QGroundControl and MAVProxy.
"""

from __future__ import annotations

import math

import pytest

from shared.mavlink_dialect import mav
from sim.sitl import Flavour, FleetConfig, Mode, SimFleet
from tests.sim.sitl.helpers import Connect, one_vehicle
from tests.support.timing import eventually

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]

ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
NAN = math.nan
ARM, LAND, RTL, TAKEOFF = 400, 21, 20, 22
SET_MODE = mav.MAV_CMD_DO_SET_MODE


def config(flavour: Flavour, gps_delay_s: float = 0.0) -> FleetConfig:
    return one_vehicle(flavour, gps_delay_s=gps_delay_s)


async def test_px4_refusals_are_temporarily_rejected(connect: Connect) -> None:
    async with SimFleet(config(Flavour.PX4, gps_delay_s=2.0)) as fleet:
        v = fleet.vehicles[0]
        c = await connect(fleet)
        assert await c.command(ARM, 1) == TEMPORARILY_REJECTED  # no GPS fix yet
        assert await c.command(SET_MODE, 1, 6, 0) == TEMPORARILY_REJECTED  # OFFBOARD, no stream
        assert await c.command(SET_MODE, 1, 4, 4) == TEMPORARILY_REJECTED  # MISSION, none
        assert await c.command(SET_MODE, 1, 42, 0) == UNSUPPORTED  # no such main mode
        c.inbox.clear()
        c.send(mav.MAVLink_set_mode_message(1, 1, 6 << 16))  # SET_MODE → DO_SET_MODE
        ack = await c.recv("COMMAND_ACK", where=lambda m: m.command == SET_MODE)
        assert ack.result == TEMPORARILY_REJECTED
        await eventually(lambda: fleet.sim_time > 2.2, 3, "GPS fix")
        assert await c.command(RTL) == ACCEPTED
        assert await c.command(ARM, 1) == TEMPORARILY_REJECTED  # not armable in AUTO.RTL
        assert await c.command(mav.MAV_CMD_NAV_LOITER_UNLIM) == ACCEPTED
        assert await c.command(ARM, 1) == ACCEPTED
        assert await c.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
        await eventually(lambda: v.mode is Mode.HOLD, 8, "takeoff complete")
        assert await c.command(ARM, 0) == TEMPORARILY_REJECTED  # in the air
        assert v.armed


async def test_ardupilot_refusals_fail(connect: Connect) -> None:
    async with SimFleet(config(Flavour.ARDUPILOT, gps_delay_s=2.0)) as fleet:
        v = fleet.vehicles[0]
        c = await connect(fleet)
        assert await c.command(ARM, 1) == FAILED  # no GPS fix
        assert await c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5) == FAILED  # disarmed
        assert await c.command(SET_MODE, 1, 3) == FAILED  # AUTO: no mission
        assert await c.command(SET_MODE, 1, 42) == FAILED  # no such mode
        assert await c.command(SET_MODE, 0, 9) == DENIED  # no CUSTOM_MODE_ENABLED
        assert v.mode is Mode.GUIDED
        assert await c.command(ARM, 1, 2989) == ACCEPTED  # ArduPilot's force-arm magic
        assert v.armed
        assert await c.command(ARM, 0) == ACCEPTED  # on the ground
        await eventually(lambda: fleet.sim_time > 2.2, 3, "GPS fix")
        assert await c.command(ARM, 1) == ACCEPTED
        assert await c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 0) == FAILED  # not upwards
        assert await c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, -3) == FAILED
        assert fleet.positions()[0, 2] == 0.0
        assert await c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 2.5) == ACCEPTED
        await eventually(lambda: fleet.positions()[0, 2] > 1.0, 10, "climb")
        assert await c.command(ARM, 0) == FAILED  # in the air
        assert await c.command(ARM, 0, 2989) == FAILED  # 2989 forces arming only
        assert v.armed
        assert await c.command(ARM, 0, 21196) == ACCEPTED
        assert not v.armed
