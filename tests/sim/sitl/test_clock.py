"""The fleet's SYSTEM_TIME is UTC from the first tick on, however long building it took."""

from __future__ import annotations

import asyncio
import time

import pytest

from sim.sitl import FleetConfig, SimFleet


async def test_the_clock_starts_with_the_tick_loop() -> None:
    fleet = SimFleet(FleetConfig(ideal=True, n=3, base_port=0, gcs_base_port=0, gcs_link=False))
    await asyncio.sleep(0.3)  # a large fleet binds for this long before the loop runs
    async with fleet:
        while fleet.stats.ticks < 5:  # noqa: ASYNC110
            await asyncio.sleep(0.01)
        lag = time.time() - fleet.utc()
        snap = fleet.vehicles[0].snapshot()
    assert abs(lag) < 0.06  # one tick or so, not the 0.3 s spent before the loop
    assert snap.time_unix_usec * 1e-6 == pytest.approx(fleet.utc(), abs=0.05)


async def test_a_pinned_epoch_is_kept() -> None:
    cfg = FleetConfig(
        ideal=True, n=1, base_port=0, gcs_base_port=0, gcs_link=False, unix_epoch=1.7e9
    )
    async with SimFleet(cfg) as fleet:
        while fleet.stats.ticks < 2:  # noqa: ASYNC110
            await asyncio.sleep(0.01)
        assert fleet.epoch == 1.7e9


async def test_late_ticks_do_not_delay_the_vehicles_clock() -> None:
    """A busy machine delays ticks (here: the loop blocked for 4 ticks, under the
    5-tick drop threshold); SYSTEM_TIME stays on UTC through it (each tick re-anchors
    the vehicles' clock to the wall clock, so a late tick is not stamped late)."""
    async with SimFleet(
        FleetConfig(ideal=True, n=2, base_port=0, gcs_base_port=0, gcs_link=False)
    ) as fleet:
        while fleet.stats.ticks < 3:  # noqa: ASYNC110
            await asyncio.sleep(0.01)
        time.sleep(4 * fleet.dt)  # noqa: ASYNC251  # deliberately stall the event loop
        start = fleet.stats.ticks
        while fleet.stats.ticks < start + 3:  # noqa: ASYNC110
            await asyncio.sleep(0.005)
        lag = time.time() - fleet.utc()
    assert abs(lag) < 0.02
