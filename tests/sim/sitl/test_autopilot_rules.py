"""Autopilot rules over real loopback UDP: failsafes end with their flight or the operator,
type_mask per flavour, the frames each flavour takes (PX4 LOCAL_NED / BODY_NED only,
ArduCopter's body and offset frames), SET_MODE acks."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest

from shared.mavlink_dialect import mav
from sim.sitl import Flavour, Mode, SimFleet
from tests.sim.sitl.helpers import one_vehicle
from tests.support.sitl_client import Client
from tests.support.timing import eventually

MakeClient = Callable[..., Client]

pytestmark = [pytest.mark.network, pytest.mark.timeout(90)]

ACCEPTED, DENIED, FAILED = 0, 2, 4
NAN = math.nan
VEL_ZERO = 0x7 | 0x1C0 | 0x800  # velocity + yaw, as the agent sends
POS_YAW = 0x38 | 0x1C0 | 0x800  # position + yaw
POS_ONLY = 0xDF8


def setpoint(
    mask: int, frame: int = mav.MAV_FRAME_LOCAL_NED, x: float = 0, y: float = 0, z: float = 0,
    vx: float = 0, vy: float = 0, vz: float = 0, yaw: float = 0,
) -> Any:  # fmt: skip
    return mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw, 0
    )


@pytest.fixture
def fly(make_client: MakeClient) -> Callable[..., Any]:
    """``async with fly(flavour, **params) as (fleet, client)``: one vehicle, a client on its
    API port that has heard a HEARTBEAT."""

    @contextlib.asynccontextmanager
    async def make(flavour: Flavour, **params: float) -> AsyncIterator[tuple[SimFleet, Client]]:
        async with SimFleet(one_vehicle(flavour, params=params)) as fleet:
            c = make_client(fleet.api_ports[0])
            c.hello()
            await c.recv("HEARTBEAT")
            yield fleet, c

    return make


async def take_off(fleet: SimFleet, c: Client, alt: float = 2.5) -> None:
    """Arm, take off to ``alt`` m and wait for the hover (PX4 AUTO.LOITER / ArduCopter GUIDED)."""
    v = fleet.vehicles[0]
    assert await c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    if v.flavour is Flavour.PX4:
        assert await c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    else:
        assert await c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == ACCEPTED
    await eventually(
        lambda: v.landed_state() == 2 and abs(fleet.positions()[0, 2] - alt) < 0.15, 15, "hover"
    )


async def heartbeat(c: Client) -> Any:
    """The next HEARTBEAT sent from now on (none already received)."""
    c.pump()
    c.inbox.clear()
    return await c.recv("HEARTBEAT")


async def stream(c: Client, msg: Any, until: Callable[[], bool], within: float, what: str) -> None:
    """Send ``msg`` every 20 ms until ``until`` holds (AssertionError after ``within`` s)."""
    for _ in range(int(within / 0.02)):
        c.send(msg)
        if until():
            return
        await asyncio.sleep(0.02)
    raise AssertionError(f"{what} did not happen within {within} s")


async def offboard(fleet: SimFleet, c: Client, msg: Any) -> None:
    """Stream ``msg`` and switch PX4 to OFFBOARD (ArduCopter is in GUIDED already)."""
    for _ in range(5):
        c.send(msg)
        await asyncio.sleep(0.02)
    if fleet.vehicles[0].flavour is Flavour.PX4:
        assert await c.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ACCEPTED
    assert fleet.vehicles[0].mode is Mode.GUIDED


async def test_offboard_loss_landing_does_not_land_the_next_flight_px4(
    fly: Callable[..., Any],
) -> None:
    async with fly(Flavour.PX4, SIM_SP_LAND_T=2.0) as (fleet, c):
        v = fleet.vehicles[0]
        await take_off(fleet, c)
        await offboard(fleet, c, setpoint(VEL_ZERO))
        # The stream stops: hold, then land; HEARTBEAT says CRITICAL meanwhile.
        await eventually(lambda: v.mode is Mode.LAND, 20, "offboard-loss landing")
        assert (await heartbeat(c)).system_status == mav.MAV_STATE_CRITICAL
        await eventually(lambda: not v.armed, 30, "touchdown and disarm")
        hb = await heartbeat(c)
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == mav.MAV_STATE_STANDBY  # the failsafe ended with the flight
        # The next flight: AUTO.TAKEOFF then AUTO.LOITER, and it stays there.
        await take_off(fleet, c)
        assert v.mode is Mode.HOLD
        t0 = fleet.sim_time
        await eventually(lambda: fleet.sim_time > t0 + 4.0, 10, "4 s of hover")
        assert v.mode is Mode.HOLD
        assert fleet.positions()[0, 2] == pytest.approx(2.5, abs=0.2)
        assert (await heartbeat(c)).system_status == mav.MAV_STATE_ACTIVE


async def test_operator_mode_change_ends_a_failsafe_ardupilot(fly: Callable[..., Any]) -> None:
    async with fly(Flavour.ARDUPILOT, SIM_SP_LAND_T=2.0) as (fleet, c):
        v = fleet.vehicles[0]
        await take_off(fleet, c)
        await offboard(fleet, c, setpoint(VEL_ZERO))
        await eventually(lambda: v.mode is Mode.BRAKE, 20, "guided-timeout brake")
        assert (await heartbeat(c)).system_status == mav.MAV_STATE_CRITICAL
        # The operator takes over in LOITER (SET_MODE, as MAVProxy sends it).
        c.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5))
        ack = await c.recv("COMMAND_ACK", where=lambda m: m.command == mav.MAVLINK_MSG_ID_SET_MODE)
        assert ack.result == ACCEPTED
        assert v.mode is Mode.HOLD
        t0 = fleet.sim_time
        await eventually(lambda: fleet.sim_time > t0 + 4.0, 10, "4 s of loiter")
        assert v.mode is Mode.HOLD  # no failsafe landing after the operator took over
        assert v.armed
        assert (await heartbeat(c)).system_status == mav.MAV_STATE_ACTIVE


# xy position (x = 3 m) + Z_IGNORE, velocity up 1 m/s (z = 0: ground, if it were used).
XY_POS_CLIMB = setpoint(0x4 | 0x1C0 | 0xC00, x=3.0, y=0.0, z=0.0, vz=-1.0)


@pytest.mark.parametrize(
    ("flavour", "x_end"),
    [
        (Flavour.PX4, 3.0),  # PX4 masks per axis: x/y targets, z only climbs
        (Flavour.ARDUPILOT, 0.0),  # ArduCopter: any position bit set ignores the position
    ],
)
async def test_z_ignored_position_is_no_ground_target(
    fly: Callable[..., Any], flavour: Flavour, x_end: float
) -> None:
    async with fly(flavour) as (fleet, c):
        await take_off(fleet, c)
        await offboard(fleet, c, XY_POS_CLIMB)
        await stream(c, XY_POS_CLIMB, lambda: fleet.positions()[0, 2] > 5.5, 20, "the climb")
        assert fleet.positions()[0, 0] == pytest.approx(x_end, abs=0.5)
        assert fleet.vehicles[0].mode is Mode.GUIDED


async def test_nan_in_a_velocity_axis_keeps_offboard_alive_px4(fly: Callable[..., Any]) -> None:
    north = setpoint(0x7 | 0x20 | 0x1C0 | 0xC00, vx=1.0, vy=0.0, vz=NAN)  # vz ignored: NaN
    async with fly(Flavour.PX4) as (fleet, c):
        v = fleet.vehicles[0]
        await take_off(fleet, c)
        await offboard(fleet, c, north)  # OFFBOARD needs accepted setpoints
        await stream(c, north, lambda: fleet.positions()[0, 0] > 2.0, 20, "flying north")
        assert v.mode is Mode.GUIDED
        # A NaN in a used field is no rejection on PX4 either: mavlink_receiver.cpp,
        # handle_message_set_position_target_local_ned, copies vx as it is (NaN: no velocity
        # target on x) and publishes offboard_control_mode while any velocity axis is not
        # NaN. The stream stays alive past COM_OF_LOSS_T (1 s) and x stops.
        nan_x = setpoint(0x7 | 0x1C0 | 0xC00, vx=NAN, vy=0.0, vz=0.0)
        t0 = fleet.sim_time
        await stream(c, nan_x, lambda: fleet.sim_time > t0 + 4.0, 20, "4 s of NaN-x setpoints")
        assert v.mode is Mode.GUIDED
        assert v.failsafe == ""
        x = fleet.positions()[0, 0]
        t1 = fleet.sim_time
        await stream(c, nan_x, lambda: fleet.sim_time > t1 + 1.0, 10, "1 s more")
        assert fleet.positions()[0, 0] == pytest.approx(x, abs=0.15)  # no x target: braked
        assert v.mode is Mode.GUIDED


@pytest.mark.parametrize("frame", [mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_OFFSET_NED])
async def test_offset_frames_are_dropped_px4(fly: Callable[..., Any], frame: int) -> None:
    """PX4 takes LOCAL_NED and BODY_NED only; any other frame is "coordinate frame
    unsupported" and the message is dropped (mavlink_receiver.cpp,
    handle_message_set_position_target_local_ned): no move, and, streamed alone, no
    setpoint keeps OFFBOARD alive."""
    async with fly(Flavour.PX4) as (fleet, c):
        v = fleet.vehicles[0]
        await take_off(fleet, c)
        await offboard(fleet, c, setpoint(VEL_ZERO))
        p0 = fleet.positions()[0].copy()
        # 3 m north of the vehicle (this height), velocity north 1 m/s: each used if taken.
        offset = setpoint(0x1C0 | 0xC00, frame=frame, x=3.0, vx=1.0)
        await stream(c, offset, lambda: v.mode is Mode.HOLD, 20, "offboard loss")
        assert v.failsafe == "setpoint timeout"
        assert fleet.positions()[0, 0] == pytest.approx(p0[0], abs=0.2)
        assert fleet.positions()[0, 1] == pytest.approx(p0[1], abs=0.2)


async def test_body_ned_velocity_is_yaw_rotated_and_position_ignored_px4(
    fly: Callable[..., Any],
) -> None:
    """PX4 BODY_NED (mavlink_receiver.cpp, handle_message_set_position_target_local_ned):
    the position is NaN whatever the mask, the velocity is rotated by the current yaw and
    the yaw is taken raw (not rotated)."""
    async with fly(Flavour.PX4) as (fleet, c):
        v = fleet.vehicles[0]
        await take_off(fleet, c)
        east = setpoint(VEL_ZERO, yaw=math.pi / 2)
        await offboard(fleet, c, east)
        await stream(c, east, lambda: abs(v.yaw - math.pi / 2) < 0.03, 20, "facing east")
        p0 = fleet.positions()[0].copy()
        # Position (0, 0, 0) used by the mask: home on the ground, were it taken. Forward
        # 1 m/s, yaw east (rotated by the yaw it would be south).
        forward = setpoint(0x1C0 | 0x800, frame=mav.MAV_FRAME_BODY_NED, vx=1.0, yaw=math.pi / 2)
        await stream(c, forward, lambda: fleet.positions()[0, 1] > p0[1] + 3.0, 20, "east 3 m")
        p = fleet.positions()[0]
        assert p[0] == pytest.approx(p0[0], abs=0.3)  # forward is east
        assert p[2] == pytest.approx(p0[2], abs=0.2)  # no ground target: height held
        assert v.yaw == pytest.approx(math.pi / 2, abs=0.05)
        assert v.mode is Mode.GUIDED


async def test_body_ned_position_is_around_the_vehicle_ardupilot(fly: Callable[..., Any]) -> None:
    async with fly(Flavour.ARDUPILOT, GUID_TIMEOUT=60.0) as (fleet, c):
        v = fleet.vehicles[0]
        await take_off(fleet, c)
        east = setpoint(POS_YAW, x=4.0, y=0.0, z=-2.5, yaw=math.pi / 2)  # face east at (4, 0)

        def at(x: float, y: float) -> bool:
            p = fleet.positions()[0]
            return math.hypot(p[0] - x, p[1] - y) < 0.15 and abs(p[2] - 2.5) < 0.15

        await stream(c, east, lambda: at(4.0, 0.0) and abs(v.yaw - math.pi / 2) < 0.05, 20, "east")
        # BODY_NED 2 m forward (z 0: this height), sent once: from (4, 0) facing east → (4, 2),
        # around where the vehicle is when it arrives (within 0.15 m of (4, 0) by then).
        x0, y0 = (float(q) for q in fleet.positions()[0, :2])
        c.send(setpoint(POS_ONLY, frame=mav.MAV_FRAME_BODY_NED, x=2.0))
        await eventually(lambda: at(x0, y0 + 2.0), 15, "2 m forward of the vehicle")
        # BODY_OFFSET_NED and LOCAL_OFFSET_NED are around the vehicle too.
        x0, y0 = (float(q) for q in fleet.positions()[0, :2])
        c.send(setpoint(POS_ONLY, frame=mav.MAV_FRAME_BODY_OFFSET_NED, x=1.0))
        await eventually(lambda: at(x0, y0 + 1.0), 15, "1 m further forward")
        x0, y0 = (float(q) for q in fleet.positions()[0, :2])
        c.send(setpoint(POS_ONLY, frame=mav.MAV_FRAME_LOCAL_OFFSET_NED, x=1.0))
        await eventually(lambda: at(x0 + 1.0, y0), 15, "1 m north")


async def test_set_mode_message_acks_ardupilot(fly: Callable[..., Any]) -> None:
    async with fly(Flavour.ARDUPILOT) as (fleet, c):
        v = fleet.vehicles[0]

        async def set_mode(base: int, custom: int) -> int:
            c.inbox.clear()
            c.send(mav.MAVLink_set_mode_message(1, base, custom))
            ack = await c.recv("COMMAND_ACK")
            assert ack.command == mav.MAVLINK_MSG_ID_SET_MODE  # 11, not DO_SET_MODE
            return int(ack.result)

        assert await set_mode(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5) == ACCEPTED
        assert v.mode is Mode.HOLD  # LOITER
        assert await set_mode(0, 9) == DENIED  # no CUSTOM_MODE_ENABLED: not taken
        assert v.mode is Mode.HOLD
        assert await set_mode(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 42) == FAILED  # no such mode
        assert await set_mode(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == ACCEPTED
        assert v.mode is Mode.GUIDED
        # COMMAND_LONG DO_SET_MODE is still acked as command 176.
        assert await c.command(mav.MAV_CMD_DO_SET_MODE, 1, 5) == ACCEPTED
        assert v.mode is Mode.HOLD
