"""Edge cases of the parameter and command protocols, answered as the real autopilots answer
them (real loopback UDP, real MAVLink bytes).

- PARAM_SET with a type other than the parameter's: PX4 (mavlink_parameters.cpp) refuses it
  with a STATUSTEXT "[pm] param types mismatch param: NAME" and changes nothing (an INT32
  write carries an integer's bytes in the float field, so taking it would store a denormal);
  ArduPilot (GCS_Param.cpp) takes the float value whatever the type.
- PROTOCOL_VERSION: PX4 sends it on REQUEST_MESSAGE(300) and MAV_CMD_REQUEST_PROTOCOL_VERSION;
  QGroundControl asks a PX4 vehicle for it and falls back to MAVLink 1 when it does not come.
  ArduPilot answers UNSUPPORTED (QGC does not ask it).
- DO_REPOSITION as COMMAND_INT with x = y = INT32_MAX: PX4 (mavlink_receiver.cpp) reads it as
  "latitude/longitude unchanged"; x = y = 0x7ff80000 (a NaN's bits) is DENIED. ArduCopter
  (handle_command_int_do_reposition) DENIES a latitude/longitude out of range. Before, both
  flavours flew off towards latitude 214°.
"""

from __future__ import annotations

import asyncio
import math
import struct
from collections.abc import Callable

import numpy as np
import pytest

from shared.mavlink_dialect import mav
from sim.sitl import Flavour, FleetConfig, Mode, SimFleet
from tests.sim.sitl.helpers import Connect, one_vehicle
from tests.support.sitl_client import Client
from tests.support.timing import eventually

MakeClient = Callable[..., Client]

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]

ACCEPTED, DENIED, UNSUPPORTED = 0, 2, 3
NAN = math.nan
INT32_MAX = 2**31 - 1
REAL32, INT32 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32
REL_ALT_INT = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def config(flavour: Flavour) -> FleetConfig:
    return one_vehicle(flavour)


def int_bits(i: int) -> float:
    """An int32's bytes as the float of PARAM_SET.param_value (PX4's bytewise encoding)."""
    return float(struct.unpack("<f", struct.pack("<i", i))[0])


async def read_param(c: Client, name: str) -> float:
    c.inbox.clear()
    c.send(mav.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
    pv = await c.recv("PARAM_VALUE", where=lambda m: m.param_id == name)
    return float(pv.param_value)


async def test_px4_refuses_a_param_set_of_the_wrong_type(connect: Connect) -> None:
    async with SimFleet(config(Flavour.PX4)) as fleet:
        c = await connect(fleet)
        c.inbox.clear()
        c.send(mav.MAVLink_param_set_message(1, 1, b"COM_DISARM_PRFLT", int_bits(5), INT32))
        st = await c.recv("STATUSTEXT")
        assert st.text == "[pm] param types mismatch param: COM_DISARM_PRFLT"
        await c.none("PARAM_VALUE", 0.3)
        assert await read_param(c, "COM_DISARM_PRFLT") == 10.0
        assert fleet.vehicles[0].tuning.disarm_preflight == 10.0
        c.send(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, REAL32))
        assert (await c.recv("STATUSTEXT")).text == "[pm] unknown param: NO_SUCH_PARAM"
        c.send(mav.MAVLink_param_set_message(1, 1, b"COM_DISARM_PRFLT", 5.0, REAL32))
        pv = await c.recv("PARAM_VALUE", where=lambda m: m.param_id == "COM_DISARM_PRFLT")
        assert pv.param_value == 5.0


async def test_ardupilot_takes_a_param_set_as_a_float_whatever_its_type(
    connect: Connect,
) -> None:
    async with SimFleet(config(Flavour.ARDUPILOT)) as fleet:
        c = await connect(fleet)
        c.inbox.clear()
        c.send(mav.MAVLink_param_set_message(1, 1, b"DISARM_DELAY", 5.0, INT32))
        pv = await c.recv("PARAM_VALUE", where=lambda m: m.param_id == "DISARM_DELAY")
        assert pv.param_value == 5.0


async def raw_frames(c: Client, msg_id: int, within: float = 1.0) -> list[bytes]:
    """Datagrams carrying message ``msg_id`` (pymavlink's dialect cannot decode id 300)."""
    out: list[bytes] = []
    for _ in range(int(within / 0.01)):
        while True:
            try:
                data = c.sock.recv(65536)
            except BlockingIOError:
                break
            if data[0] == 0xFD and int.from_bytes(data[7:10], "little") == msg_id:
                out.append(data)
            else:
                msgs = c.mav.parse_buffer(data) or []
                c.inbox.extend(m for m in msgs if m.get_type() != "BAD_DATA")
        if out:
            return out
        await asyncio.sleep(0.01)
    return out


def protocol_version(frame: bytes) -> tuple[int, int, int]:
    payload = frame[10 : 10 + frame[1]].ljust(22, b"\0")  # MAVLink 2 trims trailing zeros
    version, lo, hi = struct.unpack_from("<HHH", payload)
    return version, lo, hi


@pytest.mark.parametrize("how", ["REQUEST_MESSAGE", "REQUEST_PROTOCOL_VERSION"])
async def test_px4_sends_protocol_version(connect: Connect, how: str) -> None:
    async with SimFleet(config(Flavour.PX4)) as fleet:
        c = await connect(fleet)
        c.inbox.clear()
        if how == "REQUEST_MESSAGE":
            c.send(mav.MAVLink_command_long_message(1, 1, 512, 0, 300, 0, 0, 0, 0, 0, 0))
        else:
            c.send(mav.MAVLink_command_long_message(1, 1, 519, 0, 1, 0, 0, 0, 0, 0, 0))
        frames = await raw_frames(c, 300)
        assert frames, "no PROTOCOL_VERSION"
        assert protocol_version(frames[0]) == (200, 100, 200)
        ack = await c.recv("COMMAND_ACK")
        assert ack.result == ACCEPTED


async def test_ardupilot_has_no_protocol_version(connect: Connect) -> None:
    async with SimFleet(config(Flavour.ARDUPILOT)) as fleet:
        c = await connect(fleet)
        assert await c.command(512, 300) == UNSUPPORTED
        assert await c.command(519, 1) == UNSUPPORTED


async def reposition_int(c: Client, x: int, y: int, z: float, flags: float = 1.0) -> int:
    c.inbox.clear()
    c.send(
        mav.MAVLink_command_int_message(1, 1, REL_ALT_INT, 192, 0, 0, -1, flags, 0, NAN, x, y, z)
    )
    ack = await c.recv("COMMAND_ACK", where=lambda m: m.command == 192)
    return int(ack.result)


async def airborne(fleet: SimFleet, c: Client, alt_param: float) -> None:
    c.hello()
    await c.recv("HEARTBEAT")
    assert await c.command(400, 1) == ACCEPTED
    assert await c.command(22, 0, 0, 0, NAN, NAN, NAN, alt_param) == ACCEPTED
    await eventually(lambda: fleet.positions()[0, 2] > 2.3, 10, "takeoff")
    await asyncio.sleep(0.5)


async def test_px4_reposition_int32_max_keeps_latitude_and_longitude(
    make_client: MakeClient,
) -> None:
    async with SimFleet(config(Flavour.PX4)) as fleet:
        c = make_client(fleet.api_ports[0])
        await airborne(fleet, c, NAN)
        before = fleet.positions()[0]
        assert await reposition_int(c, INT32_MAX, INT32_MAX, 6.0) == ACCEPTED
        await eventually(lambda: fleet.positions()[0, 2] > 5.8, 10, "climb to 6 m")
        np.testing.assert_allclose(fleet.positions()[0, :2], before[:2], atol=0.3)
        assert fleet.vehicles[0].mode is Mode.HOLD
        here = fleet.positions()[0]
        assert await reposition_int(c, 0x7FF80000, 0x7FF80000, 3.0) == DENIED
        await asyncio.sleep(0.5)
        np.testing.assert_allclose(fleet.positions()[0], here, atol=0.3)


async def test_ardupilot_denies_a_reposition_out_of_range(make_client: MakeClient) -> None:
    async with SimFleet(config(Flavour.ARDUPILOT)) as fleet:
        c = make_client(fleet.api_ports[0])
        await airborne(fleet, c, 3.0)
        before = fleet.positions()[0]
        assert await reposition_int(c, INT32_MAX, INT32_MAX, 6.0) == DENIED
        assert await c.command(192, -1, 1, 0, NAN, 95.0, 8.5, 500.0) == DENIED  # COMMAND_LONG
        await asyncio.sleep(1.0)
        np.testing.assert_allclose(fleet.positions()[0], before, atol=0.3)
        assert fleet.vehicles[0].mode is Mode.GUIDED


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
async def test_get_message_interval_answers_message_interval(
    flavour: Flavour, connect: Connect
) -> None:
    """MAV_CMD_GET_MESSAGE_INTERVAL (510) was UNSUPPORTED; both autopilots answer with
    MESSAGE_INTERVAL: the stream's interval in µs, -1 when it is off, 0 when not available."""
    async with SimFleet(config(flavour)) as fleet:
        c = await connect(fleet)

        async def interval(msg_id: int) -> int:
            c.inbox.clear()
            c.send(mav.MAVLink_command_long_message(1, 1, 510, 0, msg_id, 0, 0, 0, 0, 0, 0))
            ack = await c.recv("COMMAND_ACK", where=lambda m: m.command == 510)
            assert ack.result == ACCEPTED
            mi = await c.recv("MESSAGE_INTERVAL", where=lambda m: m.message_id == msg_id)
            return int(mi.interval_us)

        lpn = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        c.send(mav.MAVLink_command_long_message(1, 1, 511, 0, lpn, 20_000, 0, 0, 0, 0, 0))
        await c.recv("COMMAND_ACK", where=lambda m: m.command == 511)
        assert await interval(lpn) == 20_000
        c.send(mav.MAVLink_command_long_message(1, 1, 511, 0, lpn, -1, 0, 0, 0, 0, 0))
        await c.recv("COMMAND_ACK", where=lambda m: m.command == 511)
        assert await interval(lpn) == -1
        assert await interval(mav.MAVLINK_MSG_ID_PARAM_VALUE) == 0  # not a stream


async def test_a_garbage_datagram_does_not_swallow_the_next_clients_frames(
    make_client: MakeClient,
) -> None:
    """Garbage that begins like a MAVLink 2 header claiming 255 bytes stayed half-parsed,
    and the next datagram — another client's good request — went into that bogus frame
    (one BAD_DATA, no answer). A datagram holds whole frames: each is parsed afresh."""
    async with SimFleet(config(Flavour.PX4)) as fleet:
        good = make_client(fleet.api_ports[0], sysid=200)
        good.hello()
        await good.recv("HEARTBEAT")
        bad = make_client(fleet.api_ports[0], sysid=201)
        bad.sock.send(b"\xfd\xff\x00\x00\x07\x01")  # a header start, then nothing
        await asyncio.sleep(0.1)
        good.inbox.clear()
        good.send(mav.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
        pv = await good.recv("PARAM_VALUE", within=2.0)
        assert pv.param_id == "MIS_TAKEOFF_ALT"


def test_the_parser_drops_a_partial_frame_between_datagrams() -> None:
    from shared.mavlink_frame import parse_datagram

    codec = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    codec.robust_parsing = True
    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav.MAVLink(None, 1, 1))
    assert parse_datagram(codec, b"\xfd\xff\x00") == []
    (m,) = parse_datagram(codec, hb)
    assert m.get_type() == "HEARTBEAT"
    # the stream parser (TCP, serial) keeps a partial frame across reads, as it must
    stream = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    assert stream.parse_buffer(hb[:5]) is None
    (m,) = stream.parse_buffer(hb[5:])
    assert m.get_type() == "HEARTBEAT"
