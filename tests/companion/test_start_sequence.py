"""The start sequence against commands and checks, sans-io: an agent with a loaded show,
an in-memory autopilot and hand-driven clocks (the sequence's own waits are real)."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator

import pytest

from companion.agent import Agent, AgentConfig, show_id_of
from companion.autopilot import parse_fc_url
from companion.ground_link import Abort, Hold, Land, LoadShow, Rtl, StartAt
from companion.lifecycle import Phase
from shared.errors import Refusal
from shared.geodesy import GeoOrigin, local_to_geodetic
from tests.companion.helpers import KEY, FakeAutopilot, GcsLink, agent_tasks, into_show
from tests.support.clocks import Clocks
from tests.support.shows import short_show
from tests.support.timing import slow

SHOW = short_show(8.0)
Rig = tuple[Agent, FakeAutopilot, Clocks, GcsLink]


class SlowArm(FakeAutopilot):
    """Arming takes a while, as it does on a real vehicle (pre-arm checks, ESC beeps)."""

    async def arm(self) -> bool:
        self.calls.append("arm")
        await asyncio.sleep(0.3)
        return True


async def loaded_agent(
    show: str = SHOW,
    fake: FakeAutopilot | None = None,
    clocks: Clocks | None = None,
    **settings: object,
) -> Rig:
    """The show loaded on an agent over ``fake`` (disarmed on its pad); ``settings``:
    AgentConfig fields beyond the rig's."""
    clocks = clocks or Clocks()
    link = GcsLink()
    cfg = AgentConfig(
        sysid=1,
        fc=parse_fc_url("udpout://127.0.0.1:9"),
        peers=None,
        **({"max_clock_offset_s": float("inf"), "connect_timeout_s": 2.0} | settings),  # type: ignore[arg-type]
    )
    fake = fake or FakeAutopilot()
    fake.telemetry.armed = False
    fake.telemetry.landed = True
    fake.telemetry.pos_ned = (0.0, 0.0, 0.0)  # on its pad
    agent = Agent(cfg, link, fake, wall=lambda: clocks.wall, monotonic=lambda: clocks.mono)
    await agent.open()
    await agent.apply(LoadShow("load", show, 1, KEY, show_id_of(show)))
    return agent, fake, clocks, link


@contextlib.asynccontextmanager
async def running(
    show: str = SHOW,
    fake: FakeAutopilot | None = None,
    clocks: Clocks | None = None,
    **settings: object,
) -> AsyncIterator[Rig]:
    """The loaded agent with a task group for what it spawns; sockets closed after."""
    agent, fake, clocks, link = await loaded_agent(show, fake, clocks, **settings)
    async with agent_tasks(agent):
        yield agent, fake, clocks, link


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    async with running() as r:
        yield r


def airborne(fake: FakeAutopilot) -> None:
    fake.telemetry.armed = True
    fake.telemetry.landed = False
    fake.telemetry.pos_ned = (0.0, 0.0, -3.0)


@pytest.mark.parametrize("command", [Abort, Land, Hold, Rtl])
async def test_a_command_before_arming_cancels_the_start(rig: Rig, command: type) -> None:
    agent, fake, clocks, _ = rig
    fake.telemetry.gps_ok = False  # the sequence waits for a fix
    await agent.apply(StartAt("start-1", clocks.wall + 10.0))
    await asyncio.sleep(0.1)
    assert agent.life.phase is Phase.PREFLIGHT
    assert await agent.apply(command("c-1")) == "start cancelled"
    assert agent.life.phase is Phase.LOADED
    fake.telemetry.gps_ok = True  # the fix arrives: nothing may arm now
    await asyncio.sleep(0.3)
    assert agent.life.phase is Phase.LOADED
    assert fake.calls == []
    assert agent.show is not None
    assert agent.show.start_utc is None


async def test_an_abort_while_arming_lands_and_never_takes_off() -> None:
    async with running(fake=SlowArm()) as (agent, fake, clocks, _):
        await agent.apply(StartAt("start-1", clocks.wall + 10.0))
        await asyncio.sleep(0.1)
        assert fake.calls == ["arm"]  # arming in progress
        await agent.apply(Abort("c-1"))
        await asyncio.sleep(0.4)
        assert fake.calls == ["arm", "land"]  # landed on the pad: disarms, no take-off
        assert agent.life.phase is Phase.LOADED


async def test_a_load_between_start_and_takeoff_is_refused(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    fake.telemetry.gps_ok = False
    await agent.apply(StartAt("start-1", clocks.wall + 10.0))
    await asyncio.sleep(0.05)
    before = agent.show
    with pytest.raises(Refusal, match="cannot load a show now"):
        await agent.apply(LoadShow("load-2", SHOW, 2, KEY, show_id_of(SHOW)))
    assert agent.show is before
    assert agent.show is not None
    assert agent.show.slot == 1


async def test_a_far_start_waits_on_the_ground_until_the_arming_lead(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    await agent.apply(StartAt("start-1", clocks.wall + 100.0))
    await asyncio.sleep(0.3)
    assert agent.life.phase is Phase.PREFLIGHT
    assert fake.calls == []  # 100 s ahead, arm lead 30 s: still on the ground
    clocks.advance(100.0 - agent.cfg.arm_lead_s + 0.5)
    await asyncio.sleep(0.3)
    assert fake.calls[:2] == ["arm", "takeoff"]


@pytest.mark.parametrize(
    ("start_in", "why"),
    [
        (-5.0, "the show started 5.0 s ago; a start may be at most 2 s late"),
        (3.0 * 86400, "at most 86400 s"),
    ],
)
async def test_a_start_in_the_past_or_too_far_ahead_is_refused(
    rig: Rig, start_in: float, why: str
) -> None:
    agent, fake, clocks, _ = rig
    with pytest.raises(Refusal) as err:
        await agent.apply(StartAt("start-1", clocks.wall + start_in))
    assert err.value.why == why
    assert agent.life.phase is Phase.LOADED
    assert fake.calls == []


async def test_the_status_carries_the_real_preflight_result(rig: Rig) -> None:
    agent, fake, _, _ = rig
    assert agent.status().extra == {
        "preflight_ok": True,
        "preflight": "",
        "neighbour_rejected": {},
        "clock_lag_allowed_ms": 0.0,  # the fake autopilot has no GNSS-time lag
    }
    fake.telemetry.battery = 0.15
    extra = agent.status().extra
    assert extra["preflight_ok"] is False
    assert extra["preflight"] == "battery 15% too low to start"


@pytest.mark.parametrize(("north_m", "ok"), [(0.5, True), (40.0, False)])
async def test_a_drone_on_the_wrong_pad_fails_preflight(north_m: float, ok: bool) -> None:
    """The local position is relative to where the autopilot booted (0 on any pad): the
    geodetic fix, placed through the show's origin and heading, tells the pads apart."""
    doc = json.loads(SHOW)
    doc["origin"] = {"lat": 47.0, "lon": 8.0, "alt_amsl": 400.0, "heading_deg": 90.0}
    async with running(json.dumps(doc)) as (agent, fake, _, _):
        assert agent.show is not None
        home = agent.show.cs.axes.to_north(agent.show.home)  # the pad, north-aligned
        home[0] += north_m
        lat, lon, alt = local_to_geodetic(GeoOrigin(47.0, 8.0, 400.0), home)
        fake.telemetry.global_pos = (float(lat), float(lon), float(alt))
        problem = agent.preflight_problem()
        assert (problem == "") is ok, problem
        if not ok:
            assert problem.startswith("40.0 m from slot 1's planned home")


async def test_low_battery_in_hold_lands() -> None:
    async with running() as (agent, fake, clocks, _):
        airborne(fake)
        await into_show(agent, fake, clocks, start_in=-2.0)
        await agent.apply(Hold("hold"))
        fake.calls.clear()
        fake.telemetry.battery = 0.05
        agent.tick(0.02)
        await asyncio.sleep(0)
        assert agent.life.phase is Phase.LANDING
        assert fake.calls == ["land"]
        assert agent.failsafe == "low battery 5%"


async def test_lost_gcs_in_hold_applies_the_land_policy() -> None:
    async with running(gcs_policy="land", gcs_timeout_s=1.0) as (agent, fake, clocks, link):
        airborne(fake)
        await into_show(agent, fake, clocks)
        await agent.apply(Hold("hold"))
        link.up = False
        for _ in range(60):
            clocks.advance(0.02)
            agent.tick(0.02)
            await asyncio.sleep(0)
        assert agent.life.phase is Phase.LANDING
        assert fake.calls[-1] == "land"


@pytest.mark.parametrize(("mode", "resent"), [("guided", True), ("land", False)])
async def test_a_land_the_autopilot_did_not_take_is_sent_again(mode: str, resent: bool) -> None:
    async with running() as (agent, fake, clocks, _):
        airborne(fake)
        await into_show(agent, fake, clocks)
        await agent.apply(Land("land"))
        assert fake.calls == ["land"]
        fake.telemetry.mode = mode  # still flying guided: the land went nowhere
        for _ in range(int(2 * agent.cfg.land_retry_s / 0.02) + 5):
            clocks.advance(0.02)
            agent.tick(0.02)
            await asyncio.sleep(0)
        assert agent.life.phase is Phase.LANDING
        assert fake.calls == (["land"] * 3 if resent else ["land"])


async def test_a_one_shot_agent_whose_start_is_refused_ends_with_the_reason() -> None:
    """Standalone (no GCS to retry or to tell the operator): a refused start ends the run."""
    agent, fake, clocks, link = await loaded_agent()
    fake.telemetry.battery = 0.15
    link.push(StartAt("start-1", clocks.wall + 10.0))
    async with asyncio.timeout(slow(5)):
        assert await agent.run() == 1
    why = "pre-flight failed at loaded (battery 15% too low to start)"
    assert link.acks == [("start-1", False, why)]
    assert agent.failsafe == f"start refused: {why}"
    assert fake.calls == []


async def test_a_disarm_before_takeoff_ends_the_start_at_once() -> None:
    """The autopilot disarms on the pad after arming (its auto-disarm, a pilot's switch):
    the start sequence waited for the take-off height until the 30 s take-off timeout."""
    async with running(exit_when_landed=False) as (agent, fake, clocks, _):
        # An earlier flight, landed: the autopilot was seen armed in it, which must not
        # count in this one (an agent that flies more than one show: it ends on no
        # landing; a one-shot agent's end on a disarm is test_core's).
        airborne(fake)
        await into_show(agent, fake, clocks)
        await agent.apply(Land("land"))
        fake.telemetry.armed, fake.telemetry.landed = False, True
        fake.telemetry.pos_ned = (0.0, 0.0, 0.0)
        agent.tick(0.02)
        assert agent.life.phase is Phase.LANDED
        await agent.apply(LoadShow("load-2", SHOW, 1, KEY, show_id_of(SHOW)))
        fake.calls.clear()
        await agent.apply(StartAt("start-1", clocks.wall + 10.0))
        await asyncio.sleep(0.1)
        assert agent.life.phase is Phase.ARMED  # the take-off never climbs
        assert fake.calls == ["arm", "takeoff"]

        async def ticks(n: int) -> None:
            for _ in range(n):
                clocks.advance(0.02)
                agent.tick(0.02)
                await asyncio.sleep(0)

        await ticks(10)  # the heartbeat still says disarmed: not yet seen armed
        assert agent.life.phase is Phase.ARMED
        fake.telemetry.armed = True
        await ticks(5)
        fake.telemetry.armed = False  # disarmed on the pad
        await ticks(2)
        assert agent.life.phase is Phase.LANDED
        assert agent.failsafe == "disarmed in armed, on the ground (not commanded)"
        assert not agent.done()  # (it flies more than one show)
        await asyncio.sleep(0.2)
        assert not [t for t in asyncio.all_tasks() if t.get_name() == "start"]  # sequence over
        assert fake.calls == ["arm", "takeoff"]  # no land, no offboard


class ClockedArm(FakeAutopilot):
    """Arming that takes ``arm_s`` of the hand-driven clocks (retries, a slow pre-arm)."""

    def __init__(self, clocks: Clocks, arm_s: float) -> None:
        super().__init__()
        self.clocks, self.arm_s = clocks, arm_s

    async def arm(self) -> bool:
        self.calls.append("arm")
        self.clocks.advance(self.arm_s)
        await asyncio.sleep(0)
        return True


def late_why(agent: Agent, late_s: float) -> str:
    lim = agent.cfg.late_start_s
    return f"the show started {late_s:.1f} s ago; a start may be at most {lim:g} s late"


@pytest.mark.parametrize("inputs_in", [True, False])
async def test_a_late_start_is_refused_on_receipt(inputs_in: bool) -> None:
    """A start whose t = 0 passed more than ``late_start_s`` ago (a GCS re-send, a stale
    message, a typo) is refused at once, acked false, and ends a one-shot agent. It was
    accepted ("starting", acked true) whenever the telemetry the pre-flight check reads
    was not in yet (no fix, no battery, no SYSTEM_TIME): the refusal hung on those."""
    agent, fake, clocks, link = await loaded_agent()
    fake.telemetry.gps_ok = inputs_in
    assert agent.cfg.late_start_s == 2.0
    link.push(StartAt("start-1", clocks.wall - 5.0))
    async with asyncio.timeout(slow(5)):
        assert await agent.run() == 1
    why = f"start too late ({late_why(agent, 5.0)})"
    assert link.acks == [("start-1", False, why)]
    assert agent.failsafe == f"start refused: {why}"
    assert agent.life.phase is Phase.LOADED
    assert agent.show is not None
    assert agent.show.start_utc is None
    await asyncio.sleep(0.1)
    assert fake.calls == []


async def test_a_start_a_second_late_flies() -> None:
    """Within the grace: the show's first seconds are on the ground at the homes."""
    async with running() as (agent, fake, clocks, _):
        assert await agent.apply(StartAt("start-1", clocks.wall - 1.0)) == "starting"
        await asyncio.sleep(0.1)
        assert fake.calls[:2] == ["arm", "takeoff"]
        assert agent.life.phase is Phase.ARMED


async def test_a_start_the_telemetry_wait_made_late_stands_down() -> None:
    """Accepted on time, but the fix came only after the grace: no arming."""
    async with running() as (agent, fake, clocks, link):
        fake.telemetry.gps_ok = False
        assert await agent.apply(StartAt("start-1", clocks.wall + 1.0)) == "starting"
        await asyncio.sleep(0.1)
        clocks.advance(4.0)  # show time +3 s
        fake.telemetry.gps_ok = True
        await asyncio.sleep(0.2)
        why = f"pre-flight failed: {late_why(agent, 3.0)}"
        assert link.acks[-1] == ("start-1", False, why)
        assert agent.life.phase is Phase.LOADED
        assert fake.calls == []


async def test_an_arm_that_ends_past_the_grace_lands_on_the_pad() -> None:
    """Checked before arming, on time; the arm took 3 s (its retries): taking off now
    would climb into a show 2.5 s in. It lands instead (disarms on the pad), never takes
    off, and the start is acked false under its own id."""
    clocks = Clocks()
    async with running(fake=ClockedArm(clocks, 3.0), clocks=clocks) as (agent, fake, _, link):
        assert await agent.apply(StartAt("start-1", clocks.wall + 0.5)) == "starting"
        await asyncio.sleep(0.2)
        assert fake.calls == ["arm", "land"]
        why = f"start too late: {late_why(agent, 2.5)}"
        assert link.acks[-1] == ("start-1", False, why)
        assert agent.life.phase is Phase.LOADED
        assert agent.show is not None
        assert agent.show.start_utc is None
        assert not [t for t in asyncio.all_tasks() if t.get_name() == "start"]
