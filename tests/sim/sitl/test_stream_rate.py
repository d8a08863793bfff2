"""Streams are sent at the rate SET_MESSAGE_INTERVAL acked, up to the SITL's 50 Hz maximum.

The fleet's tick (25 Hz) does not cap a stream: LOCAL_POSITION_NED asked for at 50 Hz
(the companion agent's control rate) comes at 50 Hz. Telemetry sub-ticks send each sample
from the plant's true state at its own time; a faster request is accepted and capped, as
ArduPilot caps it, and GET_MESSAGE_INTERVAL reports the interval actually delivered.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from typing import Any

import pytest

from sim.sitl import Flavour, FleetConfig, SimFleet
from sim.sitl.streams import MAX_STREAM_HZ, StreamSchedule
from sim.sitl.telemetry import LOCAL_POSITION_NED
from tests.support.sitl_client import Client

ACCEPTED = 0
SET_INTERVAL, GET_INTERVAL, ARM, TAKEOFF = 511, 510, 400, 22
NAN = math.nan


def _config(flavour: Flavour) -> FleetConfig:
    return FleetConfig(ideal=True, n=1, flavour=flavour, base_port=0, gcs_base_port=0, speedup=2.0)


async def _connect(fleet: SimFleet) -> Client:
    c = Client(fleet.api_ports[0])
    c.hello()
    await c.recv("HEARTBEAT")
    return c


async def _interval_us(c: Client, msg_id: int) -> int:
    """GET_MESSAGE_INTERVAL: the MESSAGE_INTERVAL answer [µs]."""
    assert await c.command(GET_INTERVAL, msg_id) == ACCEPTED
    mi = await c.recv("MESSAGE_INTERVAL", where=lambda m: m.message_id == msg_id)
    return int(mi.interval_us)


async def _samples(c: Client, sim_seconds: float) -> list[Any]:
    """LOCAL_POSITION_NED samples spanning ``sim_seconds`` of their own time_boot_ms."""
    c.inbox.clear()
    first = await c.recv("LOCAL_POSITION_NED")
    out = [first]
    while out[-1].time_boot_ms - first.time_boot_ms < sim_seconds * 1000:
        out.append(await c.recv("LOCAL_POSITION_NED"))
    return out


def _rate_hz(samples: list[Any]) -> float:
    span_s = (samples[-1].time_boot_ms - samples[0].time_boot_ms) / 1000
    return (len(samples) - 1) / span_s


@pytest.mark.network
@pytest.mark.timeout(60)
async def test_local_position_is_delivered_at_the_50_hz_acked() -> None:
    async with SimFleet(_config(Flavour.PX4)) as fleet:
        c = await _connect(fleet)
        try:
            assert await c.command(SET_INTERVAL, LOCAL_POSITION_NED, 20_000) == ACCEPTED
            assert await _interval_us(c, LOCAL_POSITION_NED) == 20_000
            # Climbing, so that every sample differs from the one before it.
            assert await c.command(ARM, 1) == ACCEPTED
            assert await c.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
            await asyncio.sleep(0.5)  # 1 s of sim time: on the way up
            samples = await _samples(c, 2.0)
        finally:
            c.close()
    assert _rate_hz(samples) >= 45.0
    steps_ms = [b.time_boot_ms - a.time_boot_ms for a, b in itertools.pairwise(samples)]
    assert min(steps_ms) >= 19  # each sample its own time, never one sample stamped twice
    climbing = [(a, b) for a, b in itertools.pairwise(samples) if b.vz < -0.3]
    assert len(climbing) > 20
    for a, b in climbing:
        # Each sample is the plant's state at its time_boot_ms: the height gained between
        # two samples is what their climb rates (vz, NED) say, not 0 (a repeat) or 2×.
        dt = (b.time_boot_ms - a.time_boot_ms) / 1000
        assert b.z - a.z == pytest.approx((a.vz + b.vz) / 2 * dt, abs=0.005)


@pytest.mark.network
@pytest.mark.timeout(60)
@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
async def test_a_rate_above_the_maximum_is_capped_and_reported_as_delivered(
    flavour: Flavour,
) -> None:
    async with SimFleet(_config(flavour)) as fleet:
        c = await _connect(fleet)
        try:
            assert await c.command(SET_INTERVAL, LOCAL_POSITION_NED, 5_000) == ACCEPTED  # 200 Hz
            capped = await _interval_us(c, LOCAL_POSITION_NED)
            samples = await _samples(c, 2.0)
        finally:
            c.close()
    assert capped == round(1e6 / MAX_STREAM_HZ) == 20_000
    assert 45.0 <= _rate_hz(samples) <= 1e6 / capped * 1.02


def test_the_schedule_sends_what_it_reports() -> None:
    """Sans-io: due() called at 50 Hz (float sums of 20 ms, as the fleet's sub-ticks) sends
    each stream at its interval(), whatever was asked."""
    for asked_us, per_s in ((20_000, 50), (33_333, 30), (10_000, 50), (100_000, 10)):
        s = StreamSchedule(rates_hz={LOCAL_POSITION_NED: 10.0}, max_hz=50.0)
        assert s.set_interval(LOCAL_POSITION_NED, asked_us)
        now, sent = 0.0, 0
        for _ in range(500):  # 10 s
            now += 0.02
            sent += LOCAL_POSITION_NED in s.due(now)
        assert sent == pytest.approx(10 * per_s, abs=1)
        assert s.interval(LOCAL_POSITION_NED) == pytest.approx(10 / sent, rel=0.01)
    fast = StreamSchedule(rates_hz={LOCAL_POSITION_NED: 10.0}, rate_scale=10.0, max_hz=50.0)
    assert fast.interval(LOCAL_POSITION_NED) == 0.02  # a scaled default is capped too


def test_the_fleet_streams_at_50_hz_whatever_its_tick() -> None:
    for tick_hz, substeps in ((25.0, 2), (50.0, 1), (10.0, 5), (100.0, 1)):
        f = SimFleet(FleetConfig(ideal=True, n=1, base_port=0, gcs_base_port=0, tick_hz=tick_hz))
        assert f.substeps == substeps
        assert f.max_stream_hz == max(MAX_STREAM_HZ, tick_hz)
        assert f.vehicles[0].schedules[0].set_interval(LOCAL_POSITION_NED, 1.0)
        assert f.vehicles[0].schedules[0].interval(LOCAL_POSITION_NED) == 1 / f.max_stream_hz
