"""Both back ends ask for their streams as soon as they hear the autopilot's heartbeat,
before any data came: a stock ArduPilot streams nothing on a port until asked, so a
back end that waited for a position first (MAVSDK's did) never came up.

The autopilot here is a bare MAVLink peer over loopback UDP that sends HEARTBEATs only
and acknowledges every command, the way ArduCopter answers before its EKF has a position.
"""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import pytest

from companion.autopilot import Flavour, parse_fc_url
from shared.mavlink_dialect import mav
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]


class HeartbeatOnly(asyncio.DatagramProtocol):
    """ArduCopter before it streams: HEARTBEAT at 2 Hz, COMMAND_ACK (ACCEPTED) to every
    COMMAND_LONG, nothing else. Records the SET_MESSAGE_INTERVAL message ids asked for."""

    def __init__(self, acks: bool = True) -> None:
        self.acks = acks
        self.codec = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.codec.robust_parsing = True
        self.peer: tuple[str, int] | None = None
        self.transport: Any = None
        self.intervals: dict[int, float] = {}
        self.first_request_at: float | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peer = addr
        for m in self.codec.parse_buffer(data) or ():
            if m.get_type() != "COMMAND_LONG":
                continue
            if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.intervals[int(m.param1)] = float(m.param2)
                if self.first_request_at is None:
                    self.first_request_at = time.monotonic()
            if self.acks:
                self.send(mav.MAVLink_command_ack_message(m.command, mav.MAV_RESULT_ACCEPTED))

    def send(self, msg: Any) -> None:
        if self.transport is not None and self.peer is not None:
            self.transport.sendto(msg.pack(self.codec), self.peer)

    async def beat(self) -> None:
        while True:
            self.send(
                mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 0, 3, 3
                )
            )
            await asyncio.sleep(0.5)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("api", ["pymavlink", "mavsdk"])
async def test_streams_are_asked_for_on_the_heartbeat_before_any_data(api: str) -> None:
    port = _free_port()
    loop = asyncio.get_running_loop()
    transport, fake = await loop.create_datagram_endpoint(
        HeartbeatOnly, local_addr=("127.0.0.1", port)
    )
    url = parse_fc_url(f"udpout://127.0.0.1:{port}")
    if api == "pymavlink":
        from companion.pymavlink_fc import PymavlinkAutopilot

        fc: object = PymavlinkAutopilot(url, 1)
    else:
        from companion.mavsdk_fc import MavsdkAutopilot

        fc = MavsdkAutopilot(url, 1)
    try:
        async with fc, asyncio.TaskGroup() as tg:  # type: ignore[attr-defined]
            beat = tg.create_task(fake.beat())
            run = tg.create_task(fc.run())  # type: ignore[attr-defined]
            try:
                async with asyncio.timeout(slow(20.0)):
                    await fc.wait_connected()  # type: ignore[attr-defined]
                    while mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in fake.intervals:  # noqa: ASYNC110
                        await asyncio.sleep(0.05)
                    while 193 not in fake.intervals:  # noqa: ASYNC110  # EKF_STATUS_REPORT
                        await asyncio.sleep(0.05)
            finally:
                beat.cancel()
                run.cancel()
        assert fc.flavour is Flavour.ARDUPILOT  # type: ignore[attr-defined]
        assert fc.handshakes == 1  # type: ignore[attr-defined]
        assert fc.telemetry.pos_ned is None  # type: ignore[attr-defined]  # no data came
        assert fake.intervals[mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(2e4)
        assert fake.intervals[193] > 0
    finally:
        transport.close()


async def test_mavsdk_teardown_waits_for_a_call_the_autopilot_never_answers() -> None:
    """A stream-rate request blocks one of MAVSDK's worker threads until the autopilot
    answers or MAVSDK gives up; the agent cancelled meanwhile must not destroy the
    plugins under that thread (teardown then hung until the test's timeout)."""
    from companion.mavsdk_fc import BLOCKING_CALL_S, MavsdkAutopilot

    port = _free_port()
    loop = asyncio.get_running_loop()
    transport, fake = await loop.create_datagram_endpoint(
        lambda: HeartbeatOnly(acks=False), local_addr=("127.0.0.1", port)
    )
    fc = MavsdkAutopilot(parse_fc_url(f"udpout://127.0.0.1:{port}"), 1)
    try:
        async with asyncio.timeout(slow(BLOCKING_CALL_S + 20.0)):
            async with fc:
                beat = asyncio.create_task(fake.beat())
                run = asyncio.create_task(fc.run())
                while not fc._blocking:  # noqa: ASYNC110  # the first rate request is out
                    await asyncio.sleep(0.02)
                run.cancel()
                beat.cancel()
                await asyncio.gather(run, beat, return_exceptions=True)
                assert fc._blocking  # still in MAVSDK's thread, unanswered
            assert not fc._blocking  # teardown waited for it before destroying
    finally:
        transport.close()
