"""The agent flies the SITL as it behaves by default: as the real autopilot of its flavour.

Started with the vehicle, before its EKF has a position, at the agent's default clock
bound: it must wait for the position (EKF_STATUS_REPORT / ESTIMATOR_STATUS), ask for its
streams (ArduPilot streams nothing until asked), switch out of the boot mode (STABILIZE /
MANUAL), accept the GNSS clock's lag, take off through the spool-up and the autopilot
model's shaped climb, fly the show and land. Over loopback UDP; the agent runs on the
wall clock, so the SITL runs in real time.
"""

from __future__ import annotations

import asyncio

import pytest

from sim.sitl import Flavour, FleetConfig, SimFleet
from tests.companion.helpers import make_agent
from tests.support.shows import short_show
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]

EKF_S = 3.0  # boot to a position
# Start the show this long after boot: the EKF, arming, ArduCopter's 3.7 s to leave the
# ground and the climb to the 1.5 m floor, with a margin for a loaded machine (MAVSDK
# learns the state from 1 Hz heartbeats: two seconds more).
LEAD_S = {"pymavlink": 15.0, "mavsdk": 17.0}


@pytest.mark.parametrize(
    ("api", "flavour"),
    [("pymavlink", Flavour.ARDUPILOT), ("mavsdk", Flavour.ARDUPILOT), ("pymavlink", Flavour.PX4)],
)
async def test_agent_flies_the_realistic_sitl(api: str, flavour: Flavour) -> None:
    show = short_show(5.0, drones=1)
    cfg = FleetConfig(
        n=1, flavour=flavour, base_port=0, gcs_base_port=0, gcs_link=False, ekf_converge_s=EKF_S
    )
    async with SimFleet(cfg) as fleet:
        assert fleet.config.plant_kind == "autopilot"
        assert not fleet.vehicles[0].positioned(0.0)
        agent, _link = make_agent(
            fleet.api_ports[0], 1, show, LEAD_S[api], api, max_clock_offset_s=0.05
        )
        async with asyncio.timeout(slow(45)):
            code = await agent.run()
        phases = [str(t.new) for t in agent.life.history]
        assert code == 0, (phases, agent.stats.failsafes)
        for p in ("preflight", "armed", "takeoff", "show", "landing", "landed"):
            assert p in phases, phases
        assert not fleet.vehicles[0].armed
        assert fleet.positions()[0, 2] < 0.05
