"""A PX4 show that descends faster than stock PX4 allows, flown as a PX4 operator flies it.

Stock PX4 limits an OFFBOARD descent to MPC_Z_VEL_MAX_DN = 1.5 m/s; this show's plan descends
at ~1.9 m/s. Against the SITL's PX4 flavour as it behaves by default, the agent refuses the
start, naming the parameter and both remedies; it flies once the operator has set the
parameter on the vehicle (``skyform sim --param``, as QGroundControl sets it on a real one),
or with ``--set-limits``, which raises it for the flight and restores it after. MPC_ACC_HOR
(3 m/s², below the show's 4 m/s²) bounds PX4's auto modes only: it is read, not raised.
Over loopback UDP, the agent on the wall clock (the SITL in real time).
"""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from shared.show.evaluate import compile_show
from shared.show.load import parse_show
from sim.sitl import Flavour, FleetConfig, SimFleet
from tests.companion.helpers import make_agent
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]

SHOW = json.dumps(
    {
        "format": "skyform-show/1", "name": "px4 descent", "drones": 1, "duration": 6.0,
        "leader": {"keyframes": [{"t": 0.0, "pos": [0, 0, 2.5]}, {"t": 3.0, "pos": [0, 0, 5.5]},
                                 {"t": 6.0, "pos": [0, 0, 2.5]}]},
        "formations": {"keyframes": [{"t": 0.0, "offsets": [[0.0, 0.0, 0.0]]}]},
        "lights": {"keyframes": [{"t": 0.0, "colors": [[255, 80, 0]]}]},
        "geofence": {"polygon": [[-50, -50], [-50, 50], [50, 50], [50, -50]]},
        "limits": {"max_speed_xy": 8, "max_speed_up": 4, "max_speed_down": 3, "max_accel": 4},
        "topology": {"kind": "complete", "pinned": "all"},
    }
)  # fmt: skip
LEAD_S = 10.0  # EKF (2 s), arming, the 1 s spool-up and the climb to the floor, a margin


def _fleet(params: dict[str, float]) -> SimFleet:
    cfg = FleetConfig(
        n=1, flavour=Flavour.PX4, base_port=0, gcs_base_port=0, gcs_link=False,
        ekf_converge_s=2.0, params=params,
    )  # fmt: skip
    return SimFleet(cfg)


def test_the_plan_descends_faster_than_stock_px4() -> None:
    cs = compile_show(parse_show(SHOW))
    vz = cs.sample(np.arange(0.0, cs.duration, 0.05)).vel[..., 2]
    assert 1.7 < -vz.min() < 2.5  # stock MPC_Z_VEL_MAX_DN: 1.5 m/s


async def test_stock_px4_refuses_naming_the_parameter_and_the_remedies() -> None:
    async with _fleet({}) as fleet:
        agent, _ = make_agent(fleet.api_ports[0], 1, SHOW, LEAD_S, autopilot_limits="check")
        async with asyncio.timeout(slow(45)):
            code = await agent.run()
        assert code != 0
        why = " ".join(agent.stats.failsafes)
        assert "MPC_Z_VEL_MAX_DN = 1.5" in why, why
        assert "set MPC_Z_VEL_MAX_DN to at least 1.8" in why, why
        assert "--set-limits" in why, why
        assert "MPC_ACC_HOR" not in why, why  # auto modes only: no reason to refuse
        assert not fleet.vehicles[0].armed


@pytest.mark.parametrize("how", ["operator set it", "--set-limits"])
async def test_px4_flies_it_once_the_descent_is_allowed(how: str) -> None:
    params = {"MPC_Z_VEL_MAX_DN": 2.0} if how == "operator set it" else {}
    limits = "check" if how == "operator set it" else "set"
    async with _fleet(params) as fleet:
        agent, _ = make_agent(fleet.api_ports[0], 1, SHOW, LEAD_S, autopilot_limits=limits)
        async with asyncio.timeout(slow(45)):
            code = await agent.run()
        assert code == 0, agent.stats.failsafes
        assert "landed" in [str(t.new) for t in agent.life.history]
        store = fleet.vehicles[0].params
        assert store.get("MPC_Z_VEL_MAX_DN") == params.get("MPC_Z_VEL_MAX_DN", 1.5)  # restored
        assert store.get("MPC_XY_VEL_MAX") == 12.0
        assert agent.autopilot_params["MPC_ACC_HOR"] == 3.0  # auto modes only: not raised
        if how == "--set-limits":
            assert agent.autopilot_params["MPC_Z_VEL_MAX_DN"] == pytest.approx(3.0)
