"""The pymavlink back end reads the vehicle's LED colour (NAMED_VALUE_INT ``LED_RGB``,
0xRRGGBB) from real MAVLink bytes, and the agent's status prefers it."""

from __future__ import annotations

from companion.autopilot import parse_fc_url
from companion.pymavlink_fc import PymavlinkAutopilot
from shared.mavlink_dialect import mav
from tests.companion import test_failsafes
from tests.companion.helpers import into_show
from tests.companion.test_failsafes import Rig, tick
from tests.support.shows import SHOW_RGB

loaded = test_failsafes.loaded  # the fixture: a loaded agent, an in-memory autopilot


def _bytes(sysid: int, name: bytes, value: int) -> bytes:
    codec = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    msg = mav.MAVLink_named_value_int_message(1234, name, value)
    return bytes(msg.pack(codec))


def test_named_value_int_led_rgb_parsed() -> None:
    ap = PymavlinkAutopilot(parse_fc_url("udpin://127.0.0.1:0"), 3)
    peer = ("127.0.0.1", 14580)
    assert ap.telemetry.led_rgb is None
    ap.on_datagram(_bytes(3, b"OTHER", 0x123456), peer)  # another value: ignored
    assert ap.telemetry.led_rgb is None
    ap.on_datagram(_bytes(4, b"LED_RGB", 0x00FF00), peer)  # another vehicle: ignored
    assert ap.telemetry.led_rgb is None
    ap.on_datagram(_bytes(3, b"LED_RGB", 0xFF8001), peer)
    assert ap.telemetry.led_rgb == (255, 128, 1)
    ap.on_datagram(_bytes(3, b"LED_RGB", 0), peer)  # lights off
    assert ap.telemetry.led_rgb == (0, 0, 0)
    assert ap.received == 3


async def test_status_carries_the_led_colour_vehicle_report_first(loaded: Rig) -> None:
    agent, fake, clocks, _ = loaded
    assert agent.status().led is None  # nothing commanded, nothing reported yet
    await into_show(agent, fake, clocks)
    await tick(agent, clocks, 3)
    assert agent.status().led == SHOW_RGB  # what the agent commanded
    fake.telemetry.led_rgb = (0, 0, 0)  # the vehicle reports its LEDs off: that wins
    assert agent.status().led == (0, 0, 0)
