"""Agents against SimFleet vehicles over real loopback UDP."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from companion.agent import run_agents
from companion.lifecycle import Phase
from sim.sitl import Flavour, SimFleet
from tests.companion.helpers import fleet_config, make_agent, short_show

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
async def test_one_agent_flies_and_lands(flavour: Flavour, tmp_path) -> None:
    show = short_show()
    async with SimFleet(fleet_config(show, flavour)) as fleet:
        agent, link = make_agent(fleet.api_ports[0], 1, show, 6.0, log_dir=tmp_path)
        async with asyncio.timeout(45):
            code = await agent.run()
        phases = [str(t.new) for t in agent.life.history]
        assert phases[-1] == "landed", phases
        for p in ("preflight", "armed", "takeoff", "show", "landing"):
            assert p in phases
        assert code == 0, agent.stats.failsafes
        err = np.asarray(agent.stats.track_err)
        assert err.size > 100
        assert float(np.sqrt(np.mean(err[len(err) // 4 :] ** 2))) < 0.6
        assert not fleet.vehicles[0].armed
        assert agent.stats.max_setpoint_xy <= 8.0 + 1e-9
        assert (tmp_path / "agent-1.tlog").stat().st_size > 1000
