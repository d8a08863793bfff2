"""A short three-drone show and helpers to fly agents against the SITL."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable

from companion.agent import Agent, AgentConfig, show_id_of
from companion.autopilot import parse_fc_url
from companion.backends import make_autopilot, open_tlog
from companion.ground_link import StandaloneLink, StartAt
from companion.lifecycle import Phase
from shared.geodesy import GeoOrigin
from shared.show.evaluate import compile_show
from shared.show.load import parse_show
from sim.sitl import Flavour, FleetConfig
from tests.support.clocks import Clocks
from tests.support.sitl_client import FAST_PARAMS
from tests.support.timing import eventually

KEY = b"k" * 32


@contextlib.asynccontextmanager
async def agent_tasks(agent: Agent) -> AsyncIterator[None]:
    """The agent's task group (what it spawns, cancelled at the end), its sockets closed
    after: the set-up every test that ticks an agent by hand needs."""
    try:
        async with agent.task_group():
            yield
    finally:
        agent.close()


async def until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    """Poll ``cond`` every 10 ms until it holds; fail after ``timeout_s`` (scaled by
    SKYFORM_TEST_SLOWDOWN, :func:`tests.support.timing.eventually`)."""
    await eventually(cond, timeout_s, every=0.01)


def fleet_config(show_json: str, flavour: Flavour = Flavour.PX4, **kw: object) -> FleetConfig:
    cs = compile_show(parse_show(show_json))
    homes = cs.axes.to_north(cs.homes)  # the SITL is north-aligned, as `skyform sim --show`
    homes[:, 2] = 0.0
    o = cs.show.origin  # placed where the show is, as `skyform sim --show`
    if o is not None and "origin" not in kw:
        kw["origin"] = GeoOrigin(o.lat, o.lon, o.alt_amsl)
    kw.setdefault("ideal", True)  # ready at once: the realistic SITL has its own tests
    return FleetConfig(
        n=cs.n, flavour=flavour, base_port=0, gcs_base_port=0, homes=homes,
        gcs_link=False, params=dict(FAST_PARAMS[flavour]), **kw,  # type: ignore[arg-type]
    )  # fmt: skip


def make_agent(
    port: int, slot: int, show_json: str, lead_s: float, api: str = "pymavlink", **kw: object
) -> tuple[Agent, StandaloneLink]:
    start = time.time() + lead_s
    link = StandaloneLink.for_show(show_json, slot, start, KEY, show_id_of(show_json))
    kw.setdefault("max_clock_offset_s", math.inf)
    cfg = AgentConfig(
        sysid=slot,
        fc=parse_fc_url(f"udpout://127.0.0.1:{port}"),
        api=api,  # type: ignore[arg-type]
        peers=None,
        **kw,  # type: ignore[arg-type]
    )
    tlog = open_tlog(cfg)
    return Agent(cfg, link, make_autopilot(cfg, tlog=tlog), tlog=tlog), link


class FakeAutopilot:
    """An in-memory :class:`~companion.autopilot.Autopilot` (sans-io agent tests)."""

    def __init__(self) -> None:
        from companion.autopilot import Flavour, Telemetry

        self.telemetry = Telemetry(
            pos_ned=(0.0, 0.0, -3.0), vel_ned=(0.0, 0.0, 0.0), armed=True, mode="guided",
            landed=False, battery=0.9, gps_ok=True,
        )  # fmt: skip
        self.flavour: Flavour | None = Flavour.PX4
        self.handshakes = 1
        self.ok = True
        self.calls: list[str] = []
        self.setpoints: list[tuple[float, float, float]] = []
        self.offboard_delay_s = 0.0

    async def __aenter__(self) -> FakeAutopilot:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    async def run(self) -> None:
        return None

    def link_ok(self) -> bool:
        return self.ok

    async def wait_connected(self) -> None:
        return None

    async def _call(self, name: str) -> bool:
        self.calls.append(name)
        return True

    async def arm(self) -> bool:
        return await self._call("arm")

    async def takeoff(self, rel_alt: float) -> bool:
        return await self._call("takeoff")

    async def start_offboard(self) -> bool:
        self.calls.append("offboard")
        if self.offboard_delay_s:  # the mode change waits for its ack (a lossy link)
            await asyncio.sleep(self.offboard_delay_s)
        return True

    def send_velocity(self, vel_ned: tuple[float, float, float], yaw: float) -> None:
        self.setpoints.append(vel_ned)

    def send_setpoint(
        self,
        vel_ned: tuple[float, float, float],
        yaw: float,
        accel_ned: tuple[float, float, float] | None = None,
        pos_ned: tuple[float, float, float] | None = None,
    ) -> None:
        self.setpoints.append(vel_ned)

    async def hold(self) -> bool:
        return await self._call("hold")

    async def land(self) -> bool:
        return await self._call("land")

    async def rtl(self) -> bool:
        return await self._call("rtl")

    def set_led(self, rgb: tuple[int, int, int]) -> None:
        return None


class GcsLink(StandaloneLink):
    """A standalone link whose ``connected`` a test can switch off."""

    up = True

    @property
    def connected(self) -> bool:
        return self.up


async def into_show(
    agent: Agent, fake: FakeAutopilot, clocks: Clocks, start_in: float = -1.0, dt: float = 0.02
) -> None:
    """Start the loaded show at ``start_in`` s from now (< 0: already running) through the
    agent's commands, fly its start sequence against ``fake`` (ready, hovering at 3 m) and
    tick once into the show (or the take-off, before t = 0) until offboard is entered;
    then clear what ``fake`` recorded."""
    await agent.apply(StartAt("start", clocks.wall + start_in))
    await until(lambda: agent.life.phase is Phase.TAKEOFF)
    agent.tick(dt)
    await until(lambda: "offboard" in fake.calls)
    fake.calls.clear()
    fake.setpoints.clear()
