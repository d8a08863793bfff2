"""Each position sample reaches the controller once, with its own time (sans-io).

The autopilot streams LOCAL_POSITION_NED at its own rate (the SITL: 25 Hz under the
agent's 50 Hz loop). A repeated sample fed to the SMDO as new reads as a stop and
then a jump, and a disturbance estimate of metres per s² (the --wire spikes).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from companion.actions import SendState
from companion.agent import Agent
from companion.neighbours import NeighbourTable, Peer
from shared.control.types import Reference
from shared.neighbour_packet import NeighbourPacket
from shared.show.files import load_show
from sim.fullstack.config import show_params
from tests.companion.helpers import FakeAutopilot
from tests.companion.test_failsafes import DT, Rig, loaded, rig  # noqa: F401  # the fixtures
from tests.support.clocks import Clocks

__all__: list[str] = []


def spy_steps(agent: Agent) -> list[float]:
    """The dt of every controller step from now on."""
    assert agent.show is not None
    ctrl = agent.show.controller
    seen: list[float] = []
    step = ctrl.step

    def spy(state: Any, ref: Any, nb: Any, dt: float) -> Any:
        seen.append(dt)
        return step(state, ref, nb, dt)

    ctrl.step = spy  # type: ignore[method-assign]
    return seen


def new_sample(fake: FakeAutopilot, clocks: Clocks, stamp: float) -> None:
    t = fake.telemetry
    t.pos_seq += 1
    t.pos_stamp = stamp
    t.pos_time = clocks.mono


async def test_a_repeated_sample_is_not_fed_again(rig: Rig) -> None:  # noqa: F811
    agent, fake, clocks, _ = rig
    steps = spy_steps(agent)
    stamp = 100.0
    for k in range(6):  # a 25 Hz stream under the 50 Hz loop
        if k % 2 == 0:
            new_sample(fake, clocks, stamp)
            stamp += 0.04
        clocks.advance(DT)
        agent.tick(DT)
    assert len(steps) == 3
    assert len(fake.setpoints) == 3  # the last setpoint stands in between
    # the first sample steps one loop period; then each integrates its own interval
    assert steps[0] == pytest.approx(DT)
    assert steps[1:] == pytest.approx([0.04, 0.04])


async def test_the_sample_time_not_the_arrival_gap(rig: Rig) -> None:  # noqa: F811
    agent, fake, clocks, _ = rig
    steps = spy_steps(agent)
    new_sample(fake, clocks, 10.0)
    agent.tick(DT)
    clocks.advance(0.1)  # the loop was held up: two samples 20 ms apart arrive together
    new_sample(fake, clocks, 10.02)
    new_sample(fake, clocks, 10.04)
    agent.tick(DT)
    assert steps[-1] == pytest.approx(0.04)


async def test_back_ends_without_counts_step_every_tick(rig: Rig) -> None:  # noqa: F811
    agent, _, clocks, _ = rig
    steps = spy_steps(agent)
    for _ in range(4):
        clocks.advance(DT)
        agent.tick(DT)
    assert steps == pytest.approx([DT] * 4)


async def test_the_plan_is_read_at_the_sample_time(rig: Rig) -> None:  # noqa: F811
    agent, fake, clocks, _ = rig
    new_sample(fake, clocks, 5.0)
    clocks.advance(0.015)  # the sample arrived 15 ms before this tick
    sent = [a for a in agent.core.step(agent.inputs(), DT) if isinstance(a, SendState)]
    ts = agent.show_time()
    assert ts is not None
    assert sent[-1].show_time == pytest.approx(ts - 0.015)  # the plan read at that time


def test_neighbours_are_carried_to_the_sample_time() -> None:
    table = NeighbourTable([2], np.array([1.0]), 0.0)
    table.bind_sysids({2: Peer(2, 2, "127.0.0.1", 9)})
    table.update(NeighbourPacket(2, 1, 0, 10.0, (1.0, 0.0, 5.0), (4.0, 0.0, 0.0)), now=0.0)
    z = np.zeros((2, 3))
    ref = Reference(z, z, z, z[0], z[0], z, z)
    nb = table.inputs(ref, 0.01, [1], at=10.03)
    assert nb.pos[0, 0] == pytest.approx([1.12, 0.0, 5.0])  # 30 ms at 4 m/s
    old = table.inputs(ref, 0.01, [1])
    assert old.pos[0, 0] == pytest.approx([1.0, 0.0, 5.0])


def test_the_sitl_flies_what_the_show_allows() -> None:
    show = load_show("shows/default.json")
    px4 = show_params(show, "px4")
    assert px4["MPC_Z_VEL_MAX_DN"] >= show.limits.max_speed_down
    assert px4["MPC_Z_VEL_MAX_UP"] >= show.limits.max_speed_up
    apm = show_params(show, "ardupilot")
    assert apm["WPNAV_SPEED_DN"] >= show.limits.max_speed_down * 100
