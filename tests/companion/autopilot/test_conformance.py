"""One conformance suite for both autopilot back ends, against both SITL flavours.

Each test runs once per back end (pymavlink, MAVSDK) and flavour (ArduPilot, PX4) on
the project's SITL over loopback UDP: connect and detect the flavour, the telemetry the
agent reads, the readiness report, arm, take off, velocity setpoints that move the
vehicle, hold, land and disarm, mode decoding, parameters, and refusals acknowledged
as refusals (a False, never an exception or a hang).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest

from companion.autopilot import Flavour, parse_fc_url
from shared.autopilot_modes import Mode
from sim.sitl import FleetConfig, SimFleet
from tests.support.sitl_client import FAST_PARAMS
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(90)]

APIS = ["pymavlink", "mavsdk"]
FLAVOURS = [Flavour.ARDUPILOT, Flavour.PX4]
CASES = [pytest.param(a, f, id=f"{a}-{f.value}") for a in APIS for f in FLAVOURS]
# What each flavour streams about its estimator (the other one never comes).
ESTIMATOR = {Flavour.ARDUPILOT: "ekf_flags", Flavour.PX4: "estimator_flags"}
TAKEOFF_M = 3.0


async def until(pred: Callable[[], bool], within: float, what: str) -> None:
    """Poll ``pred`` every 20 ms until it holds; AssertionError after ``within`` s (scaled)."""
    try:
        async with asyncio.timeout(slow(within)):
            while not pred():  # noqa: ASYNC110  # polling the back end's telemetry
                await asyncio.sleep(0.02)
    except TimeoutError:
        raise AssertionError(f"{what} did not happen within {slow(within):g} s") from None


def make_backend(api: str, port: int) -> Any:
    url = parse_fc_url(f"udpout://127.0.0.1:{port}")
    if api == "pymavlink":
        from companion.pymavlink_fc import PymavlinkAutopilot

        return PymavlinkAutopilot(url, 1)
    from companion.mavsdk_fc import MavsdkAutopilot

    return MavsdkAutopilot(url, 1)


@contextlib.asynccontextmanager
async def connected(api: str, flavour: Flavour) -> AsyncIterator[tuple[Any, SimFleet]]:
    """A one-vehicle SITL of ``flavour`` and the ``api`` back end connected to it, its
    position streaming."""
    cfg = FleetConfig(
        ideal=True, n=1, flavour=flavour, base_port=0, gcs_base_port=0, gcs_link=False,
        params=dict(FAST_PARAMS[flavour]),
    )  # fmt: skip
    async with SimFleet(cfg) as fleet:
        fc = make_backend(api, fleet.api_ports[0])
        async with fc:
            run = asyncio.create_task(fc.run())
            try:
                async with asyncio.timeout(slow(15)):
                    await fc.wait_connected()
                await until(fc.link_ok, 10, "position stream")
                yield fc, fleet
            finally:
                run.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await run


async def climb(fc: Any, fleet: SimFleet) -> None:
    """Arm and take off to TAKEOFF_M, asserting each step."""
    await until(lambda: fc.telemetry.home_amsl is not None, 10, "home altitude")
    assert await fc.arm()
    await until(lambda: fc.telemetry.armed, 5, "armed reported")
    assert await fc.takeoff(TAKEOFF_M)
    await until(lambda: fleet.positions()[0, 2] > TAKEOFF_M - 0.5, 20, "takeoff")
    await until(lambda: fc.telemetry.landed is False, 5, "in the air reported")


def stream(fc: Any, vel: tuple[float, float, float]) -> asyncio.Task[None]:
    """Velocity setpoints at 20 Hz until cancelled, as the agent streams them."""

    async def go() -> None:
        while True:
            fc.send_velocity(vel, 0.0)
            await asyncio.sleep(0.05)

    return asyncio.create_task(go())


@pytest.mark.parametrize(("api", "flavour"), CASES)
async def test_connects_and_the_telemetry_arrives(api: str, flavour: Flavour) -> None:
    async with connected(api, flavour) as (fc, fleet):
        t = fc.telemetry
        assert fc.flavour is flavour
        assert fc.handshakes == 1
        await until(lambda: t.battery is not None and t.landed is not None, 5, "state")
        await until(lambda: t.home_amsl is not None and t.fc_unix is not None, 5, "home, UTC")
        await until(lambda: t.clock_offset() is not None, 5, "clock offset")
        assert t.pos_ned is not None
        truth = fleet.positions()[0]  # local ENU-up = NED with z down (north-aligned)
        assert t.pos_ned[0] == pytest.approx(truth[0], abs=0.05)
        assert t.pos_ned[2] == pytest.approx(-truth[2], abs=0.05)
        assert t.armed is False
        assert t.landed is True
        assert 0.0 < t.battery <= 1.0
        assert abs(t.clock_offset()) < 0.5
        assert t.geodetic() is not None


@pytest.mark.parametrize(("api", "flavour"), CASES)
async def test_readiness_comes_from_the_flavours_estimator(api: str, flavour: Flavour) -> None:
    async with connected(api, flavour) as (fc, _fleet):
        t = fc.telemetry
        await until(lambda: getattr(t, ESTIMATOR[flavour]) is not None, 5, "estimator report")
        await until(lambda: t.gps_fix is not None and t.gps_ok, 5, "GNSS fix and health")
        other = next(v for f, v in ESTIMATOR.items() if f is not flavour)
        assert getattr(t, other) is None  # the other flavour's message is never asked for
        assert t.gps_fix >= 3


@pytest.mark.parametrize(("api", "flavour"), CASES)
async def test_arm_take_off_fly_hold_land_disarm(api: str, flavour: Flavour) -> None:
    async with connected(api, flavour) as (fc, fleet):
        v = fleet.vehicles[0]
        await climb(fc, fleet)
        sp = stream(fc, (1.0, 0.0, 0.0))
        try:
            await asyncio.sleep(0.3)  # PX4 enters OFFBOARD only once setpoints stream
            assert await fc.start_offboard()
            await until(lambda: fc.telemetry.mode == "guided", 5, "guided reported")
            assert v.mode is Mode.GUIDED
            n0 = fleet.positions()[0, 0]
            await until(lambda: fleet.positions()[0, 0] - n0 > 1.0, 10, "north at 1 m/s")
            assert fc.telemetry.pos_ned[0] > n0 + 0.5  # and the back end saw it
        finally:
            sp.cancel()
        assert await fc.hold()
        await until(lambda: fc.telemetry.mode == "hold", 5, "hold reported")
        assert v.mode is (Mode.BRAKE if flavour is Flavour.ARDUPILOT else Mode.HOLD)
        assert await fc.land()
        await until(lambda: fc.telemetry.mode == "land", 5, "land reported")
        await until(lambda: not v.armed, 30, "landed and disarmed")
        await until(lambda: not fc.telemetry.armed, 5, "disarmed reported")
        await until(lambda: fc.telemetry.landed is True, 5, "on the ground reported")
        assert fleet.positions()[0, 2] == pytest.approx(0.0, abs=0.05)


@pytest.mark.parametrize(("api", "flavour"), CASES)
async def test_rtl_and_a_pilots_mode_are_decoded(api: str, flavour: Flavour) -> None:
    async with connected(api, flavour) as (fc, fleet):
        v = fleet.vehicles[0]
        await climb(fc, fleet)
        assert await fc.rtl()
        await until(lambda: fc.telemetry.mode == "rtl", 5, "rtl reported")
        assert v.mode is Mode.RTL
        v.mode = Mode.POSCTL  # a pilot's position mode (ArduCopter POSHOLD, PX4 POSCTL)
        await until(lambda: fc.telemetry.mode == "manual", 5, "pilot's mode reported")
        v.mode = Mode.MISSION  # neither the agent's nor a pilot's
        await until(lambda: fc.telemetry.mode == "other", 5, "mission reported as other")


@pytest.mark.parametrize(("api", "flavour"), CASES)
async def test_parameters_are_read_and_set(api: str, flavour: Flavour) -> None:
    name = next(iter(FAST_PARAMS[flavour]))
    async with connected(api, flavour) as (fc, fleet):
        got = await fc.read_params([name, "NO_SUCH_PARAM"])
        assert set(got) == {name}  # an unknown name is left out
        assert got[name] == pytest.approx(FAST_PARAMS[flavour][name])
        assert await fc.set_param(name, got[name] + 1.0)
        assert fleet.vehicles[0].params.get(name) == pytest.approx(got[name] + 1.0)
        assert (await fc.read_params([name]))[name] == pytest.approx(got[name] + 1.0)


@pytest.mark.parametrize(("api", "flavour"), CASES)
async def test_refusals_are_acknowledged_as_refusals(api: str, flavour: Flavour) -> None:
    async with connected(api, flavour) as (fc, fleet):
        v = fleet.vehicles[0]
        assert not await fc.takeoff(TAKEOFF_M)  # disarmed: refused, not raised
        assert not v.armed
        assert fleet.positions()[0, 2] == pytest.approx(0.0, abs=1e-6)
        assert fc.link_ok()  # a refusal leaves the link as it was
        assert math.isfinite(fc.telemetry.pos_ned[0])
