"""pymavlink round trips over real loopback UDP: every command, accepted and denied."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable

import pytest

from shared.mavlink_dialect import mav
from sim.sitl import Flavour, FleetConfig, Mode, SimFleet
from tests.sim.sitl.helpers import Connect, one_vehicle
from tests.support.sitl_client import Client
from tests.support.timing import eventually

MakeClient = Callable[..., Client]

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]

ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
NAN = math.nan


@pytest.fixture
async def px4() -> AsyncIterator[SimFleet]:
    async with SimFleet(one_vehicle(Flavour.PX4)) as fleet:
        yield fleet


@pytest.fixture
async def apm() -> AsyncIterator[SimFleet]:
    async with SimFleet(one_vehicle(Flavour.ARDUPILOT)) as fleet:
        yield fleet


def mode_of(fleet: SimFleet, i: int = 0) -> Mode:
    return fleet.vehicles[i].mode


async def test_heartbeat_identity_px4(px4: SimFleet, connect: Connect) -> None:
    c = await connect(px4)
    hb = await c.recv("HEARTBEAT")
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == (4 << 16 | 3 << 24)  # AUTO.LOITER
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.get_srcSystem() == 1
    assert hb.get_srcComponent() == 1


async def test_heartbeat_identity_ardupilot_and_gcs_link(apm: SimFleet, connect: Connect) -> None:
    api, gcs = await connect(apm, 0), await connect(apm, 1)
    for c in (api, gcs):
        hb = await c.recv("HEARTBEAT")
        assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.custom_mode == 4  # GUIDED
    # A mode change on the API link shows on the GCS link too.
    assert await api.command(mav.MAV_CMD_DO_SET_MODE, 1, 5) == ACCEPTED
    hb = await gcs.recv("HEARTBEAT", where=lambda m: m.custom_mode == 5)
    assert hb.custom_mode == 5  # LOITER


async def test_arm_denied_without_gps_then_accepted_idempotent(connect: Connect) -> None:
    cfg = one_vehicle(gps_delay_s=2.0)
    async with SimFleet(cfg) as fleet:
        c = await connect(fleet)
        st = await c.recv("SYS_STATUS")
        assert not st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_GPS
        assert await c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == TEMPORARILY_REJECTED
        assert not fleet.vehicles[0].armed
        await eventually(lambda: fleet.sim_time > 2.2, 3, "GPS fix")
        for _ in range(3):  # MAVSDK resends: each answer is the same
            assert await c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert fleet.vehicles[0].armed
        hb = await c.recv("HEARTBEAT", where=lambda m: m.base_mode & 128)
        assert hb.system_status == mav.MAV_STATE_ACTIVE
        assert await c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED
        assert await c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == ACCEPTED
        assert not fleet.vehicles[0].armed


async def test_takeoff_land_rtl_round_trip(px4: SimFleet, connect: Connect) -> None:
    c = await connect(px4)
    v = px4.vehicles[0]
    assert await c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == DENIED
    assert await c.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    assert await c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == TEMPORARILY_REJECTED  # RTL
    assert await c.command(mav.MAV_CMD_NAV_LOITER_UNLIM) == ACCEPTED
    assert await c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert await c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    assert await c.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    ext = await c.recv("EXTENDED_SYS_STATE", where=lambda m: m.landed_state == 3)
    assert ext.landed_state == mav.MAV_LANDED_STATE_TAKEOFF
    await eventually(lambda: v.mode is Mode.HOLD, 8, "takeoff complete")
    assert px4.positions()[0, 2] == pytest.approx(2.5, abs=0.2)
    # In the air: disarm is refused unless forced.
    assert await c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == TEMPORARILY_REJECTED
    gp = await c.recv("GLOBAL_POSITION_INT")
    assert gp.relative_alt == pytest.approx(2500, abs=300)
    assert await c.command(mav.MAV_CMD_NAV_LAND) == ACCEPTED
    await c.recv("EXTENDED_SYS_STATE", where=lambda m: m.landed_state == 4)
    await eventually(lambda: not v.armed, 12, "land and disarm")
    assert px4.positions()[0, 2] == 0.0
    hb = await c.recv("HEARTBEAT", where=lambda m: not m.base_mode & 128)
    assert hb.system_status == mav.MAV_STATE_STANDBY


async def test_set_mode_rules_px4(px4: SimFleet, connect: Connect) -> None:
    c = await connect(px4)
    # OFFBOARD (main 6) is refused until setpoints stream.
    assert await c.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == TEMPORARILY_REJECTED
    sp = mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x9C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    c.send(sp)
    await asyncio.sleep(0.05)
    assert await c.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ACCEPTED
    assert mode_of(px4) is Mode.GUIDED
    assert await c.command(mav.MAV_CMD_DO_SET_MODE, 1, 4, 4) == TEMPORARILY_REJECTED  # no mission
    assert await c.command(mav.MAV_CMD_DO_SET_MODE, 1, 42, 0) == UNSUPPORTED
    # SET_MODE (message 11) with the packed PX4 custom_mode: PX4 makes it a DO_SET_MODE
    # and acks that (command 176; ArduPilot acks command 11, test_autopilot_rules.py).
    c.inbox.clear()
    c.send(mav.MAVLink_set_mode_message(1, 1, 4 << 16 | 6 << 24))
    ack = await c.recv("COMMAND_ACK")
    assert (ack.command, ack.result) == (mav.MAV_CMD_DO_SET_MODE, ACCEPTED)
    assert mode_of(px4) is Mode.LAND


async def test_unknown_and_requests(apm: SimFleet, connect: Connect) -> None:
    c = await connect(apm)
    assert await c.command(31337) == UNSUPPORTED
    assert await c.command(mav.MAV_CMD_REQUEST_MESSAGE, 9999) == UNSUPPORTED
    assert await c.command(mav.MAV_CMD_REQUEST_MESSAGE, NAN) == UNSUPPORTED
    assert await c.command(mav.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED
    av = await c.recv("AUTOPILOT_VERSION")
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    assert await c.command(mav.MAV_CMD_REQUEST_MESSAGE, 242) == ACCEPTED
    home = await c.recv("HOME_POSITION")
    assert home.latitude == round(apm.config.origin.lat * 1e7)
    c.send(mav.MAVLink_timesync_message(0, 12345))
    ts = await c.recv("TIMESYNC")
    assert ts.ts1 == 12345
    assert ts.tc1 > 0


async def test_set_message_interval(px4: SimFleet, connect: Connect) -> None:
    c = await connect(px4)
    assert await c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20_000) == ACCEPTED  # 50 Hz
    assert await c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == ACCEPTED  # off
    assert await c.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == UNSUPPORTED
    t0 = px4.sim_time
    await asyncio.sleep(0.5)
    c.inbox.clear()
    await asyncio.sleep(0.5)
    c.pump()
    dt = px4.sim_time - t0 - 0.5 * 4.0
    n_local = sum(m.get_type() == "LOCAL_POSITION_NED" for m in c.inbox)
    n_att = sum(m.get_type() == "ATTITUDE" for m in c.inbox)
    assert n_att == 0
    # Streamed at the 50 Hz asked (telemetry sub-ticks), not capped at the 25 Hz tick.
    assert n_local >= 0.8 * 50 * dt


async def test_params(apm: SimFleet, connect: Connect) -> None:
    c = await connect(apm)
    c.send(mav.MAVLink_param_request_list_message(1, 1))
    first = await c.recv("PARAM_VALUE")
    names = {first.param_id}
    for _ in range(first.param_count - 1):
        names.add((await c.recv("PARAM_VALUE")).param_id)
    assert "RTL_ALT" in names
    assert len(names) == first.param_count
    c.send(mav.MAVLink_param_request_read_message(1, 1, b"PILOT_TKOFF_ALT", -1))
    pv = await c.recv("PARAM_VALUE", where=lambda m: m.param_id == "PILOT_TKOFF_ALT")
    assert pv.param_value == 250.0
    assert pv.param_type == mav.MAV_PARAM_TYPE_REAL32
    c.send(mav.MAVLink_param_set_message(1, 1, b"PILOT_TKOFF_ALT", 500.0, 9))
    pv = await c.recv("PARAM_VALUE", where=lambda m: m.param_id == "PILOT_TKOFF_ALT")
    assert pv.param_value == 500.0
    assert apm.vehicles[0].tuning.takeoff_alt == 5.0
    c.send(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    await c.none("PARAM_VALUE", 0.3, lambda m: m.param_id == "NO_SUCH_PARAM")


async def test_empty_mission_download(apm: SimFleet, connect: Connect) -> None:
    c = await connect(apm)
    for mtype in (0, 1, 2):
        c.send(mav.MAVLink_mission_request_list_message(1, 1, mtype))
        cnt = await c.recv("MISSION_COUNT")
        assert (cnt.count, cnt.mission_type) == (0, mtype)
    c.send(mav.MAVLink_mission_clear_all_message(1, 1, 0))
    ack = await c.recv("MISSION_ACK")
    assert ack.type == mav.MAV_MISSION_ACCEPTED
    c.send(mav.MAVLink_mission_count_message(1, 1, 3, 0))
    ack = await c.recv("MISSION_ACK")
    assert ack.type == mav.MAV_MISSION_UNSUPPORTED


async def test_led_control_shows_in_telemetry(px4: SimFleet, connect: Connect) -> None:
    c = await connect(px4)
    rgb = [0xFF, 0x80, 0x00] + [0] * 21
    c.send(mav.MAVLink_led_control_message(1, 1, 0, 255, 3, rgb))
    led = await c.recv("NAMED_VALUE_INT", where=lambda m: m.value != 0)
    assert led.name == "LED_RGB"
    assert led.value == 0xFF8000
    assert px4.vehicles[0].led_rgb == 0xFF8000


async def test_ftp_is_nakked(apm: SimFleet, connect: Connect) -> None:
    c = await connect(apm)
    payload = [7, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0] + [0] * 239
    c.send(mav.MAVLink_file_transfer_protocol_message(0, 1, 1, payload))
    m = await c.recv("FILE_TRANSFER_PROTOCOL")
    assert list(m.payload[:4]) == [8, 0, 0, 129]  # seq + 1, NAK


async def test_signing_rejects_unsigned(make_client: MakeClient) -> None:
    key = bytes(range(32))
    cfg = one_vehicle(signing_key=key)
    async with SimFleet(cfg) as fleet:
        plain = make_client(fleet.api_ports[0])
        plain.hello()
        plain.send(mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        await plain.none("COMMAND_ACK", 0.4)
        signed = make_client(fleet.api_ports[0], signing_key=key)
        assert await signed.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED


async def test_many_vehicles_answer_only_for_themselves(make_client: MakeClient) -> None:
    cfg = one_vehicle(n=3)
    async with SimFleet(cfg) as fleet:
        assert len(set(fleet.api_ports + fleet.gcs_ports)) == 6
        clients = [make_client(p) for p in fleet.api_ports]
        for i, c in enumerate(clients):
            c.hello()
            hb = await c.recv("HEARTBEAT")
            assert hb.get_srcSystem() == i + 1
        # Vehicle 1's port hears a command for system 2: silence, and nobody arms.
        c0 = clients[0]
        c0.send(mav.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        await c0.none("COMMAND_ACK", 0.4)
        assert not any(v.armed for v in fleet.vehicles)
        assert await clients[1].command(400, 1, target=2) == ACCEPTED
        assert [v.armed for v in fleet.vehicles] == [False, True, False]
        # Broadcast (target 0) is for everyone who hears it: only vehicle 3 here.
        assert await clients[2].command(400, 1, target=0) == ACCEPTED
        assert [v.armed for v in fleet.vehicles] == [False, True, True]


async def test_system_time_is_utc(px4: SimFleet, connect: Connect) -> None:
    import time

    c = await connect(px4)
    st = await c.recv("SYSTEM_TIME")
    # Simulated time runs 4x here, so allow for the speed-up since the fleet started.
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 5.0


async def test_gcs_out_pushes_without_being_asked() -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.setblocking(False)
        cfg = FleetConfig(ideal=True, n=2, base_port=0, gcs_base_port=0, gcs_out=gcs.getsockname())
        async with SimFleet(cfg) as fleet:
            rx = mav.MAVLink(None, 255, 190)
            seen: set[int] = set()
            for _ in range(200):
                try:
                    data = gcs.recv(4096)
                except BlockingIOError:
                    await asyncio.sleep(0.01)
                    continue
                for m in rx.parse_buffer(data) or []:
                    if m.get_type() == "HEARTBEAT":
                        seen.add(m.get_srcSystem())
                if seen == {1, 2}:
                    break
            assert seen == {1, 2}
            assert all(not links[0].has_peers for links in fleet.links)  # API links stay quiet
