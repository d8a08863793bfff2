"""MAVSDK-Python 4.x against the SITL, in the style of MAVSDK's own examples."""

from __future__ import annotations

import asyncio
import math

import pytest

from shared.geodesy import local_to_geodetic
from sim.sitl import Flavour, FleetConfig, SimFleet
from tests.support.timing import eventually

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from tests.support.timing import slow  # noqa: E402

pytestmark = [pytest.mark.network, pytest.mark.timeout(90)]

SPEEDUP = 2.0


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
async def test_mavsdk_arm_takeoff_offboard_land(flavour: Flavour) -> None:
    cfg = FleetConfig(
        ideal=True, n=1, flavour=flavour, base_port=0, gcs_base_port=0, speedup=SPEEDUP
    )
    async with SimFleet(cfg) as fleet:
        conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(conf) as sdk:
            await sdk.add_any_connection(f"udpout://127.0.0.1:{fleet.api_ports[0]}")
            system = await sdk.first_autopilot(timeout_s=10)
            assert system is not None
            telemetry = TelemetryAsync(system)
            action = ActionAsync(system)
            offboard = OffboardAsync(system)
            async with asyncio.timeout(slow(10)):
                async for health in telemetry.subscribe_health():
                    if health.is_global_position_ok and health.is_home_position_ok:
                        break
            await action.arm()
            await action.takeoff()
            await eventually(lambda: fleet.positions()[0, 2] > 2.0, 15, "takeoff")
            await asyncio.sleep(1.0)
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await offboard.start()
            p0 = fleet.positions()[0].copy()
            for k in range(70):  # 3.5 s of wall time at 20 Hz: north 2 m/s, east 1 m/s
                await offboard.set_velocity_ned(VelocityNedYaw(2.0, 1.0, 0.0, 0.0))
                await asyncio.sleep(0.05)
                if k == 39:  # past the transient (4 s simulated): steady state from here
                    p1, t1 = fleet.positions()[0].copy(), fleet.sim_time
            p2, t2 = fleet.positions()[0].copy(), fleet.sim_time
            mode = fleet.vehicles[0].mode.value
            assert mode == "guided"
            assert abs((p2 - p0)[2]) < 0.3
            # Steady state: the autopilot's velocity loop (PI) flies the commanded velocity,
            # not the 92 % a loop without an integral term leaves against the airframe drag.
            mean = (p2 - p1)[:2] / (t2 - t1)
            assert mean == pytest.approx([2.0, 1.0], abs=0.04)
            v = fleet.velocities()[0]
            assert math.hypot(v[0] - 2.0, v[1] - 1.0) < 0.03
            await offboard.stop()
            await action.land()
            await eventually(lambda: not fleet.vehicles[0].armed, 30, "land and disarm")
            assert fleet.positions()[0, 2] == pytest.approx(0.0, abs=1e-6)
            async with asyncio.timeout(slow(5)):
                async for armed in telemetry.subscribe_armed():
                    if not armed:
                        break


async def test_mavsdk_two_vehicles_each_answers_for_itself() -> None:
    cfg = FleetConfig(
        ideal=True, n=2, flavour=Flavour.PX4, base_port=0, gcs_base_port=0, speedup=SPEEDUP
    )
    async with SimFleet(cfg) as fleet:
        conf = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(conf) as sdk:
            for port in fleet.api_ports:
                await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
            assert await sdk.first_autopilot(timeout_s=10) is not None
            systems: list[object] = []

            async def two() -> bool:
                systems[:] = await sdk.get_systems()
                return len(systems) == 2

            for _ in range(100):
                if await two():
                    break
                await asyncio.sleep(0.05)
            assert len(systems) == 2
            by_id = {await s.get_system_id(): s for s in systems}  # type: ignore[attr-defined]
            assert set(by_id) == {1, 2}
            # Arm vehicle 2 only: MAVSDK sends to both ports, vehicle 1 must ignore it.
            await ActionAsync(by_id[2]).arm()
            assert [v.armed for v in fleet.vehicles] == [False, True]
            # Its reported position is the true one, through the geodesy around the origin.
            telemetry = TelemetryAsync(by_id[2])
            stream = telemetry.subscribe_position()
            pos = await asyncio.wait_for(anext(stream), slow(5))
            await stream.aclose()
            truth = fleet.positions()[1]
            lat, lon, _ = local_to_geodetic(cfg.origin, truth)
            assert pos.latitude_deg == pytest.approx(float(lat), abs=1e-6)
            assert pos.longitude_deg == pytest.approx(float(lon), abs=1e-6)
            assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.05)
            await ActionAsync(by_id[2]).disarm()
            assert not fleet.vehicles[1].armed
