"""``--fc serial:DEV:BAUD`` over a pty pair bridged to a SITL vehicle's UDP port."""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import Callable

import pytest

from companion.autopilot import Flavour, parse_fc_url
from companion.pymavlink_fc import PymavlinkAutopilot
from sim.sitl import SimFleet
from tests.companion.helpers import fleet_config
from tests.support.shows import short_show
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(30)]


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, on_data: Callable[[bytes], object]) -> None:
        self.on_data = on_data

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.on_data(data)


async def test_serial_link_through_a_pty() -> None:
    loop = asyncio.get_running_loop()
    master, slave = os.openpty()
    device = os.ttyname(slave)
    os.set_blocking(master, False)
    async with SimFleet(fleet_config(short_show())) as fleet:
        # The "radio": pty master <-> the vehicle's UDP API port.
        tr, _ = await loop.create_datagram_endpoint(
            lambda: _Udp(lambda d: os.write(master, d)),
            remote_addr=("127.0.0.1", fleet.api_ports[0]),
        )

        def pty_rx() -> None:
            with contextlib.suppress(BlockingIOError):
                tr.sendto(os.read(master, 4096))

        loop.add_reader(master, pty_rx)
        try:
            tr.sendto(b"")  # nothing yet: the vehicle learns us from the first real packet
            fc = PymavlinkAutopilot(parse_fc_url(f"serial:{device}:921600"), 1)
            async with fc, asyncio.TaskGroup() as tg:
                task = tg.create_task(fc.run())
                async with asyncio.timeout(slow(8)):
                    await fc.wait_connected()
                    while fc.telemetry.battery is None or not fc.telemetry.gps_ok:  # noqa: ASYNC110
                        await asyncio.sleep(0.05)
                assert fc.flavour is Flavour.PX4
                assert fc.handshakes == 1
                assert fc.telemetry.pos_ned is not None
                assert await fc.arm()
                assert fleet.vehicles[0].armed
                assert await fc.takeoff(2.0)
                await asyncio.sleep(1.0)
                assert fleet.positions()[0][2] > 0.3  # climbing
                assert await fc.land()
                task.cancel()
            assert fc.received > 20
            assert fc.bad == 0
        finally:
            loop.remove_reader(master)
            tr.close()
            os.close(master)
            os.close(slave)


async def test_serial_port_that_cannot_open_is_a_connection_error() -> None:
    fc = PymavlinkAutopilot(parse_fc_url("serial:/dev/does-not-exist:921600"), 1)
    with pytest.raises(ConnectionError, match="cannot open the serial port"):
        await fc.__aenter__()
