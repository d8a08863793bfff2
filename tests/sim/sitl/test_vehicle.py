"""The autopilot state machine without sockets: the fleet is stepped by hand (fast)."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.geodesy import local_to_geodetic
from sim.sitl import Flavour, Mode, Vehicle
from sim.sitl.inbound import CommandIn, LedControlIn
from tests.sim.sitl.helpers import UNDER_LOAD
from tests.sim.sitl.stepped import VEL_YAW, airborne, cmd, fleet, offboard, run, send, sp

NAN = math.nan
POS_ONLY = 0xDF8
POS_VEL = 0xDC0


def mode(v: Vehicle) -> Mode:
    return v.mode


def test_setpoint_timeout_holds_then_lands() -> None:
    f = fleet(params={"COM_OF_LOSS_T": 0.5, "SIM_SP_LAND_T": 2.0})
    v = airborne(f)
    offboard(f)
    for _ in range(20):  # 1 s of 1 m/s north at 20 Hz
        send(f, sp(1, VEL_YAW, vx=1.0))
        run(f, 0.05)
    assert mode(v) is Mode.GUIDED
    run(f, 0.6)
    assert mode(v) is Mode.HOLD
    assert v.failsafe == "setpoint timeout"
    x_hold = f.positions()[0, 0]
    run(f, 1.0)
    assert f.positions()[0, 0] == pytest.approx(x_hold, abs=0.6)  # braked and held
    run(f, 1.0)
    assert mode(v) is Mode.LAND
    run(f, 8.0)
    assert f.positions()[0, 2] == 0.0
    assert not v.armed


def test_ardupilot_guided_position_and_global_setpoints() -> None:
    f = fleet(Flavour.ARDUPILOT)
    v = airborne(f)
    assert mode(v) is Mode.GUIDED  # ArduCopter takes off inside GUIDED
    for _ in range(160):
        send(f, sp(1, POS_ONLY, x=5.0, y=-3.0, z=-6.0))  # NED around home
        run(f, 0.05)
    np.testing.assert_allclose(f.positions()[0], [5.0, -3.0, 6.0], atol=0.2)
    lat, lon, _ = local_to_geodetic(f.config.origin, np.array([[0.0, 4.0, 0.0]]))
    for _ in range(160):
        send(f, sp(6, POS_ONLY, x=lat[0] * 1e7, y=lon[0] * 1e7, z=3.0, is_global=True))
        run(f, 0.05)
    np.testing.assert_allclose(f.positions()[0], [0.0, 4.0, 3.0], atol=0.25)


def test_body_frame_velocity_follows_yaw() -> None:
    f = fleet()
    v = airborne(f)
    offboard(f)
    for _ in range(60):  # turn to face east
        send(f, sp(1, VEL_YAW, yaw=math.pi / 2))
        run(f, 0.05)
    assert v.yaw == pytest.approx(math.pi / 2, abs=0.05)
    p0 = f.positions()[0].copy()
    for _ in range(40):  # body forward 2 m/s → east
        send(f, sp(8, 0x5C7, vx=2.0))
        run(f, 0.05)
    d = f.positions()[0] - p0
    # The plant's velocity loop lags (τ 0.35 s); drag costs ~8 % until its integrator catches up.
    assert d[1] > 2.0
    assert abs(d[0]) < 0.3


def test_rtl_returns_home_and_lands() -> None:
    f = fleet(params={"RTL_RETURN_ALT": 5.0})
    v = airborne(f)
    offboard(f)
    for _ in range(60):
        send(f, sp(1, POS_VEL, x=8.0, y=6.0, z=-3.0))
        run(f, 0.05)
    assert send(f, cmd(20)) == 0
    run(f, 3.0)
    assert f.positions()[0, 2] == pytest.approx(5.0, abs=0.5)  # climbed first
    run(f, 25.0)
    np.testing.assert_allclose(f.positions()[0], [0.0, 0.0, 0.0], atol=0.3)
    assert not v.armed
    assert v.landed_state() == 1


def test_attitude_tilts_into_acceleration_and_battery_drains() -> None:
    f = fleet()
    v = airborne(f)
    offboard(f)
    soc0 = v.battery.soc
    send(f, sp(1, VEL_YAW, vx=5.0))
    run(f, 0.3)
    s = v.snapshot()
    assert s.pitch < -0.1
    assert abs(s.roll) < 0.02
    assert s.vel_ned[0] > 1.0
    assert v.battery.soc < soc0
    assert s.current > 10.0
    run(f, 5.0)
    assert abs(v.snapshot().pitch) < 0.05  # steady speed: level (no drag model in tilt)


def test_never_below_ground_and_forced_disarm_falls() -> None:
    f = fleet()
    v = airborne(f)
    assert send(f, cmd(400, 0)) == 1  # in the air: PX4 TEMPORARILY_REJECTED
    assert send(f, cmd(400, 0, 21196)) == 0  # forced
    run(f, 3.0)
    assert f.positions()[0, 2] == 0.0
    assert not v.armed


def test_led_pattern_off_and_seed_plant() -> None:
    f = fleet(plant="seed")
    v = f.vehicles[0]
    send(f, LedControlIn(255, 190, 1, 1, 0, 255, bytes([1, 2, 3])))
    assert v.led_rgb == 0x010203
    send(f, LedControlIn(255, 190, 1, 1, 0, 0, b""))
    assert v.led_rgb == 0
    airborne(f)


def test_commands_for_other_systems_are_ignored() -> None:
    f = fleet(n=2)
    assert send(f, cmd(400, 1, target=2), i=0) is None
    assert not f.vehicles[0].armed


@settings(UNDER_LOAD, max_examples=150)
@given(
    command=st.sampled_from([16, 17, 20, 21, 22, 176, 178, 192, 400, 410, 511, 512, 520, 999]),
    params=st.lists(
        st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=7, max_size=7
    ),
)
def test_any_command_gets_one_ack_and_never_raises(command: int, params: list[float]) -> None:
    f = fleet(Flavour.PX4)
    f.step()
    replies = f.vehicles[0].handle(cmd(command, *params), 0, f.sim_time)
    acks = [r for r in replies if r.message.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1
    f.step()


def test_hold_against_wind() -> None:
    f = fleet(wind="steady=6@270")  # from the west: blows east
    airborne(f)
    run(f, 10.0)
    # The velocity loop's integrator and the hold loop keep the drone near its takeoff point.
    assert 0.0 < f.positions()[0, 1] < 1.0  # pushed east a little, not blown away
    assert f.vehicles[0].mode is Mode.HOLD


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_do_reposition(flavour: Flavour) -> None:
    f = fleet(flavour)
    v = airborne(f)
    lat, lon, alt = local_to_geodetic(f.config.origin, np.array([6.0, -4.0, 5.0]))
    target = (float(lat) * 1e7, float(lon) * 1e7, float(alt))
    if flavour is Flavour.ARDUPILOT:
        assert send(f, cmd(17)) == 0  # LOITER: reposition needs the change-mode flag
        assert send(f, CommandIn(255, 190, 1, 1, 192, (-1, 0, 0, NAN, *target), 0, True, 5)) == 2
    assert send(f, CommandIn(255, 190, 1, 1, 192, (-1, 1, 0, NAN, *target), 0, True, 5)) == 0
    run(f, 10.0)
    np.testing.assert_allclose(f.positions()[0], [6.0, -4.0, 5.0], atol=0.2)
    assert mode(v) is (Mode.HOLD if flavour is Flavour.PX4 else Mode.GUIDED)


async def test_a_failing_tick_loop_surfaces_from_async_with() -> None:
    f = fleet()

    def boom() -> None:
        raise RuntimeError("plant exploded")

    f.substep = boom  # type: ignore[method-assign]  # what the tick loop calls
    with pytest.raises(ExceptionGroup) as info:
        async with f:
            await asyncio.sleep(5)  # cancelled as soon as the loop fails
    assert info.group_contains(RuntimeError, match="plant exploded")
    assert f.links == []


def test_global_position_is_local_position_through_geodesy() -> None:
    f = fleet(n=2)
    v = f.vehicles[1]  # home (0, 3, 0): its LOCAL_POSITION_NED is around that home
    assert send(f, cmd(400, 1, target=2), i=1) == 0
    assert send(f, cmd(22, 0, 0, 0, NAN, NAN, NAN, NAN, target=2), i=1) == 0
    run(f, 4.0)
    s = v.snapshot()
    hx, hy, hz = v.home
    local = np.array([[hx + s.ned[0], hy + s.ned[1], hz - s.ned[2]]])
    lat, lon, alt = local_to_geodetic(f.config.origin, local)
    assert s.lat == pytest.approx(float(lat[0]), abs=1e-9)
    assert s.lon == pytest.approx(float(lon[0]), abs=1e-9)
    assert s.alt_amsl == pytest.approx(float(alt[0]), abs=1e-6)
    assert s.alt_rel == pytest.approx(-s.ned[2], abs=1e-9)
    hlat, hlon, _ = local_to_geodetic(f.config.origin, np.array([[0.0, 3.0, 0.0]]))
    assert (s.home_lat, s.home_lon) == pytest.approx((float(hlat[0]), float(hlon[0])))
