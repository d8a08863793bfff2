"""A vehicle that disarms under the agent, and one that never says it has landed:
standalone agents against SimFleet vehicles over real loopback UDP."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

import pytest

from companion.lifecycle import Phase
from companion.pymavlink_fc import PymavlinkAutopilot
from sim.sitl import SimFleet
from sim.sitl.inbound import CommandIn
from tests.companion.helpers import fleet_config, make_agent
from tests.support.shows import short_show
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(45)]

FORCED_DISARM = (0.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # MAV_CMD_COMPONENT_ARM_DISARM params


async def _until(cond: Callable[[], bool], limit_s: float = 15.0) -> None:
    async with asyncio.timeout(slow(limit_s)):
        while not cond():  # noqa: ASYNC110  # poll the agent's state
            await asyncio.sleep(0.02)


async def test_a_kill_switch_mid_show_ends_a_standalone_agent() -> None:
    """Disarmed in the air 1 s into a 10 s show (the pilot's kill switch): the agent went
    on streaming setpoints to the falling vehicle until the show's end, then 'landed' it
    and exited 0. Now it stops at once, says why, and exits 1 like any failed show."""
    show = short_show(10.0)
    async with SimFleet(fleet_config(show)) as fleet:
        agent, _ = make_agent(fleet.api_ports[0], 1, show, 3.0)
        vehicle = fleet.vehicles[0]
        seen: dict[str, float] = {}

        async def kill() -> None:
            await _until(lambda: agent.life.phase is Phase.SHOW and (agent.show_time() or 0) > 1)
            kill_cmd = CommandIn(255, 190, 1, 1, 400, FORCED_DISARM, 0, False, 0)
            vehicle.handle(kill_cmd, 0, fleet.sim_time)
            assert not vehicle.armed
            seen["t"] = time.monotonic()

        async with asyncio.timeout(slow(30)), asyncio.TaskGroup() as tg:
            tg.create_task(kill())
            r = tg.create_task(agent.run())
        code = r.result()
        assert time.monotonic() - seen["t"] < 2.0  # the heartbeat (2 Hz) and a tick
        n = agent.stats.setpoints
        await asyncio.sleep(0.2)
        assert agent.stats.setpoints == n
    last = agent.life.history[-1]
    assert (last.old, last.new, last.event) == (Phase.SHOW, Phase.LANDED, "disarmed")
    assert agent.failsafe.startswith("disarmed in show")
    assert code == 1
    assert (agent.show_time() or 0) < 5.0  # long before the show's end


async def test_an_autopilot_without_a_landed_state_still_ends_the_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """No EXTENDED_SYS_STATE reaches the agent (landed state unknown): it flew, landed
    and then waited for a touchdown for ever; disarmed, low and still is one now."""
    handle = PymavlinkAutopilot._handle

    def no_landed_state(self: PymavlinkAutopilot, m: Any) -> None:
        if m.get_type() != "EXTENDED_SYS_STATE":
            handle(self, m)

    monkeypatch.setattr(PymavlinkAutopilot, "_handle", no_landed_state)
    show = short_show(4.0)
    async with SimFleet(fleet_config(show)) as fleet:
        agent, _ = make_agent(fleet.api_ports[0], 1, show, 3.0)
        async with asyncio.timeout(slow(30)):
            code = await agent.run()
        assert not fleet.vehicles[0].armed
    assert agent.fc.telemetry.landed is None
    phases = [str(t.new) for t in agent.life.history]
    assert phases[-2:] == ["landing", "landed"], phases
    assert agent.life.history[-1].reason.startswith("disarmed, low and still")
    assert code == 0, agent.stats.failsafes
