"""A pilot takes a vehicle over mid-show (a GCS mode change to a stick mode), over real
loopback UDP: the agent must stand off, not pull the vehicle back at the show's end.

Before: the agent went on streaming (ignored) setpoints and at the show's end sent its
NAV_LAND, switching the vehicle out of the pilot's POSCTL / LOITER into LAND.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable

import pytest

from companion.lifecycle import Phase
from shared.autopilot_modes import Mode
from shared.mavlink_dialect import mav
from sim.sitl import Flavour, SimFleet
from tests.companion.helpers import fleet_config, make_agent
from tests.support.shows import short_show
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]


async def _until(cond: Callable[[], bool], limit_s: float = 15.0) -> None:
    async with asyncio.timeout(slow(limit_s)):
        while not cond():  # noqa: ASYNC110  # poll the agent's state
            await asyncio.sleep(0.02)


def _gcs_set_mode(port: int, flavour: Flavour, mode: Mode) -> None:
    """DO_SET_MODE as a ground station (sysid 255) sends it, as real MAVLink bytes."""
    codec = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    if flavour is Flavour.PX4:
        main, sub = {Mode.POSCTL: (3, 0), Mode.LAND: (4, 6)}[mode]
    else:
        main, sub = {Mode.HOLD: (5, 0), Mode.LAND: (9, 0)}[mode]  # LOITER, LAND
    cmd = mav.MAV_CMD_DO_SET_MODE
    msg = mav.MAVLink_command_long_message(1, 1, cmd, 0, 1, main, sub, 0, 0, 0, 0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(3):  # a lost datagram on a loaded host; the command is idempotent
            s.sendto(msg.pack(codec), ("127.0.0.1", port))


@pytest.mark.parametrize(
    ("flavour", "api", "pilot_mode"),
    [
        (Flavour.PX4, "pymavlink", Mode.POSCTL),
        (Flavour.PX4, "mavsdk", Mode.POSCTL),
        (Flavour.ARDUPILOT, "pymavlink", Mode.HOLD),  # the SITL's HOLD is ArduCopter LOITER
    ],
)
async def test_a_pilot_mode_mid_show_is_left_to_the_pilot(
    flavour: Flavour, api: str, pilot_mode: Mode
) -> None:
    show = short_show(4.0)
    async with SimFleet(fleet_config(show, flavour)) as fleet:
        lead = 4.5 if api == "mavsdk" else 3.0
        agent, _ = make_agent(fleet.api_ports[0], 1, show, lead, api=api)
        vehicle = fleet.vehicles[0]
        port = fleet.api_ports[0]
        modes: list[Mode] = []

        async def pilot() -> None:
            await _until(lambda: agent.life.phase is Phase.SHOW and (agent.show_time() or 0) > 1)
            _gcs_set_mode(port, flavour, pilot_mode)
            await _until(lambda: vehicle.mode is pilot_mode, 2.0)
            await _until(lambda: agent.life.phase is Phase.HOLD, 3.0)
            n = agent.stats.setpoints
            # Past the show's end (4 s): the vehicle stays the pilot's.
            while (agent.show_time() or 0) < 6.0:
                modes.append(vehicle.mode)
                await asyncio.sleep(0.05)
            assert agent.stats.setpoints == n  # not one setpoint after the takeover
            _gcs_set_mode(port, flavour, Mode.LAND)  # the pilot lands it

        async with asyncio.timeout(slow(45)), asyncio.TaskGroup() as tg:
            tg.create_task(pilot())
            r = tg.create_task(agent.run())
        code = r.result()
    assert set(modes) == {pilot_mode}, modes  # no land, hold or offboard from the agent
    assert agent.failsafe.startswith("pilot took control in show"), agent.stats.failsafes
    phases = [str(t.new) for t in agent.life.history]
    assert phases[-2:] == ["hold", "landed"], phases
    assert code == 1  # the show was not flown to its end
