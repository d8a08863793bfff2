"""Each failsafe, sans-io: the agent's tick against an in-memory autopilot and clocks."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator

import numpy as np
import pytest

from companion.agent import Agent, AgentConfig, show_id_of
from companion.autopilot import parse_fc_url
from companion.ground_link import Hold, Land, LoadShow
from companion.lifecycle import Phase
from companion.safety import Fence, predicted_breach
from shared.frames import ned_to_local
from shared.show.load import parse_show
from tests.companion.helpers import KEY, FakeAutopilot, GcsLink, agent_tasks, into_show
from tests.support.clocks import Clocks
from tests.support.shows import short_show

SHOW = short_show(8.0)
DT = 0.02
Rig = tuple[Agent, FakeAutopilot, Clocks, GcsLink]


def phase_of(agent: Agent) -> Phase:
    return agent.life.phase


@pytest.fixture
async def loaded(request: pytest.FixtureRequest) -> AsyncIterator[Rig]:
    """An agent with the show loaded (slot 1), an in-memory autopilot ready on the pad's
    reference at 3 m, hand-driven clocks; no clock bound. Parametrised (indirect), the
    parameter is a dict of AgentConfig settings."""
    clocks = Clocks()
    link = GcsLink()
    kw = {"max_clock_offset_s": math.inf} | getattr(request, "param", {})
    cfg = AgentConfig(sysid=1, fc=parse_fc_url("udpout://127.0.0.1:9"), peers=None, **kw)
    fake = FakeAutopilot()
    agent = Agent(cfg, link, fake, wall=lambda: clocks.wall, monotonic=lambda: clocks.mono)
    await agent.open()
    async with agent_tasks(agent):
        await agent.apply(LoadShow("load", SHOW, 1, KEY, show_id_of(SHOW)))
        yield agent, fake, clocks, link


@pytest.fixture
async def rig(loaded: Rig) -> Rig:
    """The loaded agent started 1 s ago, in the show phase over its reference, nothing
    failing, nothing recorded yet."""
    agent, fake, clocks, _ = loaded
    await into_show(agent, fake, clocks)
    put_on_reference(agent, fake)
    return loaded


def put_on_reference(agent: Agent, fake: FakeAutopilot, dz: float = 0.0) -> None:
    assert agent.show is not None
    ts = agent.show_time()
    assert ts is not None
    p = agent.core.reference(ts).pos[0] - agent.show.home
    p[2] += dz
    n = -ned_to_local(-p)  # local → NED is its own inverse
    fake.telemetry.pos_ned = (float(n[0]), float(n[1]), float(n[2]))


async def tick(agent: Agent, clocks: Clocks, n: int = 1) -> None:
    for _ in range(n):
        clocks.advance(DT)
        agent.tick(DT)
        await asyncio.sleep(0)  # let spawned commands run


async def test_nothing_failing_keeps_the_show(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    await tick(agent, clocks, 10)
    assert phase_of(agent) is Phase.SHOW
    assert len(fake.setpoints) == 10
    assert agent.failsafe == ""
    assert fake.calls == []


async def test_low_battery_lands(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    await tick(agent, clocks)
    fake.telemetry.battery = 0.15
    await tick(agent, clocks, 2)
    assert phase_of(agent) is Phase.LANDING
    assert "land" in fake.calls
    assert agent.stats.failsafes == ["low battery 15%"]
    n = len(fake.setpoints)
    await tick(agent, clocks, 5)
    assert len(fake.setpoints) == n  # no more setpoints once landing


async def test_predicted_altitude_breach_holds_then_lands(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    top = parse_show(SHOW).limits.max_altitude
    assert agent.show is not None
    up = top - float(agent.core.reference(1.0).pos[0][2]) - 0.5  # 0.5 m under the ceiling
    put_on_reference(agent, fake, dz=up)
    fake.telemetry.vel_ned = (0.0, 0.0, -1.0)  # climbing 1 m/s: over the top in 0.5 s
    await tick(agent, clocks)
    assert phase_of(agent) is Phase.HOLD
    assert fake.calls[-1] == "hold"
    assert "altitude" in agent.failsafe
    assert "predicted above" in agent.failsafe
    await tick(agent, clocks, int(agent.cfg.hold_then_land_s / DT) - 5)
    assert phase_of(agent) is Phase.HOLD
    await tick(agent, clocks, 10)
    assert phase_of(agent) is Phase.LANDING
    assert fake.calls[-1] == "land"


async def test_predicted_geofence_breach_holds_then_lands(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    assert agent.show is not None
    home = agent.show.home
    fake.telemetry.pos_ned = (47.0 - home[0], 0.0 - home[1], -3.0)  # 3 m inside the fence
    fake.telemetry.vel_ned = (3.0, 0.0, 0.0)  # north at 3 m/s: out in 1 s
    await tick(agent, clocks)
    assert phase_of(agent) is Phase.HOLD
    assert agent.failsafe.startswith("geofence breach predicted")
    await tick(agent, clocks, int(agent.cfg.hold_then_land_s / DT) + 5)
    assert phase_of(agent) is Phase.LANDING
    assert fake.calls[-2:] == ["hold", "land"]


def test_predicted_breach_is_pure() -> None:
    show = parse_show(SHOW)
    z = np.zeros(3)
    assert predicted_breach(np.array([0.0, 0.0, 5.0]), z, 1.5, show) == ""
    assert "altitude" in predicted_breach(
        np.array([0.0, 0.0, show.limits.max_altitude - 1]), np.array([0, 0, 1.0]), 1.5, show
    )
    assert "geofence" in predicted_breach(np.array([49.0, 0, 5]), np.array([1.0, 0, 0]), 1.5, show)
    assert "geofence" in predicted_breach(np.array([60.0, 0, 5]), z, 1.5, show)
    # A non-convex (L-shaped) fence: its notch is outside.
    ell = Fence(np.array([(0.0, 0.0), (0.0, 20.0), (10.0, 20.0), (10.0, 10.0), (20.0, 10.0),
                          (20.0, 0.0)]), convex=False)  # fmt: skip
    assert predicted_breach(np.array([5.0, 15.0, 5.0]), z, 1.5, show, ell) == ""
    assert "geofence" in predicted_breach(np.array([15.0, 15.0, 5.0]), z, 1.5, show, ell)
    assert "geofence" in predicted_breach(np.array([15.0, 5.0, 5]), np.array([0, 5.0, 0]), 1.5,
                                          show, ell)  # fmt: skip


def _bound(limit: float) -> dict[str, float]:
    return {"max_clock_offset_s": limit, "connect_timeout_s": 0.3}  # (waits for SYSTEM_TIME)


@pytest.mark.parametrize(
    ("offset", "loaded", "refused"),
    [(0.2, _bound(0.05), "clock not synced: offset 200 ms > 50 ms"), (0.02, _bound(0.05), ""),
     (None, _bound(0.05), "clock not synced: no SYSTEM_TIME from the autopilot"),
     (None, _bound(math.inf), "")],
    indirect=["loaded"],
)  # fmt: skip
async def test_clock_not_synced_refuses_to_start(
    loaded: Rig, offset: float | None, refused: str
) -> None:
    agent, fake, clocks, link = loaded
    fake.telemetry.pos_ned = (0.0, 0.0, 0.0)  # on the ground at home
    if offset is not None:
        fake.telemetry.fc_unix = clocks.wall - offset
        fake.telemetry.fc_unix_at = clocks.wall
    assert agent.preflight_problem() == refused
    if refused:
        from companion.ground_link import StartAt
        from shared.errors import Refusal

        if offset is not None:  # every input there: refused at once, under the command's id
            with pytest.raises(Refusal) as err:
                await agent.apply(StartAt("start-7", clocks.wall + 5))
            assert err.value.why == refused
        else:  # waits for SYSTEM_TIME first, then refuses under the same id
            await agent.apply(StartAt("start-7", clocks.wall + 5))
            await asyncio.sleep(0.4)
            assert link.acks[-1] == ("start-7", False, f"pre-flight failed: {refused}")
        assert phase_of(agent) is Phase.LOADED  # back to loaded, never armed
        assert "arm" not in fake.calls


def _gcs(policy: str, timeout_s: float) -> dict[str, object]:
    return {"gcs_policy": policy, "gcs_timeout_s": timeout_s}


@pytest.mark.parametrize(
    ("loaded", "phase", "call"),
    [(_gcs("continue", 2.0), Phase.SHOW, None), (_gcs("hold", 2.0), Phase.HOLD, "hold"),
     (_gcs("land", 2.0), Phase.LANDING, "land")],
    indirect=["loaded"],
)  # fmt: skip
async def test_lost_gcs_policy(rig: Rig, phase: Phase, call: str | None) -> None:
    agent, fake, clocks, link = rig
    link.up = False
    await tick(agent, clocks)
    assert phase_of(agent) is Phase.SHOW  # not before the timeout
    await tick(agent, clocks, int(agent.cfg.gcs_timeout_s / DT) + 2)
    assert phase_of(agent) is phase
    if call is None:
        assert agent.failsafe == ""
        assert fake.calls == []
        # Default: continue, then land at the show's end.
        clocks.advance(8.0)
        await tick(agent, clocks, 2)
        assert phase_of(agent) is Phase.LANDING
        assert fake.calls[-1] == "land"
    else:
        assert agent.failsafe == "ground link lost"
        assert fake.calls[-1] == call


@pytest.mark.parametrize("loaded", [_gcs("land", 1.0)], indirect=True)
async def test_gcs_back_before_the_timeout_changes_nothing(rig: Rig) -> None:
    agent, _fake, clocks, link = rig
    link.up = False
    await tick(agent, clocks, int(agent.cfg.gcs_timeout_s / DT) - 10)
    link.up = True
    await tick(agent, clocks, 20)
    link.up = False
    await tick(agent, clocks, int(agent.cfg.gcs_timeout_s / DT) - 10)
    assert phase_of(agent) is Phase.SHOW


async def test_lost_neighbours_continue_on_leader_pinning(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    assert agent.show is not None
    assert agent.nlink is not None
    table = agent.show.table
    assert table.slots == [2, 3]
    # Both neighbours are heard, then fall silent.
    from shared.neighbour_packet import NeighbourPacket, encode

    ref = agent.core.reference(1.0)
    start = agent.show.start_utc  # this run's packets (the start bound the link to it)
    assert start is not None
    for s in (2, 3):
        p = tuple(float(x) for x in ref.pos[s - 1])
        pkt = NeighbourPacket(s, agent.show.show_id, 1, 1.0, p, (0.0, 0.0, 0.0), start=start)  # type: ignore[arg-type]
        agent.nlink.on_datagram(encode(pkt, KEY))
    from companion.neighbours import Peer

    agent.set_peers({s: Peer(s, s, "127.0.0.1", 9) for s in (1, 2, 3)})
    for s in (2, 3):
        pkt = NeighbourPacket(s, agent.show.show_id, 2, 1.01, p, (0.0, 0.0, 0.0), start=start)  # type: ignore[arg-type]
        agent.nlink.on_datagram(encode(pkt, KEY))
    assert table.alive(clocks.mono) == [True, True]
    await tick(agent, clocks, 60)  # 1.2 s of silence: both dropped
    assert table.alive(clocks.mono) == [False, False]
    assert phase_of(agent) is Phase.SHOW
    assert agent.failsafe == ""
    # Still tracking the leader: displaced 1 m east of the reference, it steers back west.
    put_on_reference(agent, fake)
    n = fake.telemetry.pos_ned
    assert n is not None
    fake.telemetry.pos_ned = (n[0], n[1] + 1.0, n[2])
    await tick(agent, clocks, 5)
    v_east = [sp[1] for sp in fake.setpoints[-3:]]
    assert all(np.isfinite(v_east))
    assert max(v_east) < -0.1, v_east


async def test_fc_link_loss_stops_commanding_and_recovers(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    await tick(agent, clocks, 5)
    n = len(fake.setpoints)
    fake.ok = False
    await tick(agent, clocks, 20)
    assert len(fake.setpoints) == n  # nothing sent while the link is down
    assert agent.failsafe == "flight-controller link lost"
    assert agent.status().fc_link is False
    assert agent.status().failsafe == agent.failsafe
    fake.ok = True
    fake.handshakes = 2
    await tick(agent, clocks, 5)
    await asyncio.sleep(0.3)  # _enter_offboard waits for setpoints to stream
    assert len(fake.setpoints) == n + 5
    assert agent.failsafe == ""
    assert phase_of(agent) is Phase.SHOW
    assert fake.calls == ["offboard"]  # re-entered offboard


async def test_fc_link_back_with_the_autopilot_landing_lands(rig: Rig) -> None:
    agent, fake, clocks, _ = rig
    await tick(agent, clocks, 2)
    fake.ok = False
    await tick(agent, clocks, 5)
    fake.ok = True
    fake.telemetry.mode = "land"
    await tick(agent, clocks, 2)
    assert phase_of(agent) is Phase.LANDING


async def test_a_command_while_entering_offboard_is_not_undone(rig: Rig) -> None:
    """An RTL in the 0.25 s before the switch to offboard: the switch must not follow it
    (it left the drone in offboard with no setpoints, the RTL lost)."""
    agent, fake, clocks, _ = rig
    from companion.ground_link import Rtl

    fake.ok = False  # a link loss mid-show: offboard entered again on its return
    await tick(agent, clocks)
    fake.ok = True
    await tick(agent, clocks)  # the switch to offboard is scheduled
    await agent.apply(Rtl("rtl-1"))
    await asyncio.sleep(0.4)
    assert fake.calls == ["rtl"]
    assert phase_of(agent) is Phase.RTL


async def test_a_hold_while_offboard_is_in_flight_is_sent_again(rig: Rig) -> None:
    agent, slow, clocks, _ = rig
    from companion.ground_link import Hold

    slow.offboard_delay_s = 0.3  # the mode change waits for its ack (resends on a lossy link)
    slow.ok = False  # a link loss mid-show: offboard entered again on its return
    await tick(agent, clocks)
    slow.ok = True
    await tick(agent, clocks)
    await asyncio.sleep(0.35)  # offboard asked, its ack not yet in
    await agent.apply(Hold("hold-1"))
    await asyncio.sleep(0.4)
    assert slow.calls == ["offboard", "hold", "hold"]  # the hold has the last word
    assert phase_of(agent) is Phase.HOLD


async def test_fc_link_back_on_rtl_keeps_returning(rig: Rig) -> None:
    """An RTL, then a short FC link loss: on return the drone still returns home (it was
    read as a land, and the landing phase's re-sent NAV_LAND landed it in place)."""
    agent, fake, clocks, _ = rig
    from companion.ground_link import Rtl

    await tick(agent, clocks, 2)
    await agent.apply(Rtl("rtl-1"))
    fake.telemetry.mode = "rtl"
    fake.ok = False
    await tick(agent, clocks, 5)
    fake.ok = True
    await tick(agent, clocks, int(2 * agent.cfg.land_retry_s / DT))
    assert phase_of(agent) is Phase.RTL
    assert fake.calls == ["rtl"]


@pytest.mark.parametrize("loaded", [_gcs("hold", 1.0)], indirect=True)
async def test_lost_gcs_hold_is_sent_once(rig: Rig) -> None:
    """The hold policy holds once; it re-fired the hold (a mode command awaited in the
    control loop, a logged transition) on every tick while the GCS stayed away."""
    agent, fake, clocks, link = rig
    link.up = False
    await tick(agent, clocks, int(3.0 / DT))
    assert phase_of(agent) is Phase.HOLD
    assert fake.calls == ["hold"]
    assert [tr.event for tr in agent.life.history].count("hold") == 1


async def test_low_battery_lands_once_with_no_setpoint_after_it(rig: Rig) -> None:
    """Ticks that come back to back (a late loop does not sleep between them) must not
    each start a land, nor send a setpoint on the tick the low battery is seen."""
    agent, fake, clocks, _ = rig
    await tick(agent, clocks)
    n = len(fake.setpoints)
    fake.telemetry.battery = 0.15
    for _ in range(3):  # no await in between: a spawned land has not run yet
        clocks.advance(DT)
        agent.tick(DT)
    await asyncio.sleep(0)
    await tick(agent, clocks, 5)
    assert phase_of(agent) is Phase.LANDING
    assert fake.calls == ["land"]
    assert len(fake.setpoints) == n
    assert [tr.event for tr in agent.life.history].count("land") == 1


@pytest.mark.parametrize(("phase", "show_time"), [(Phase.SHOW, 1.0), (Phase.TAKEOFF, -2.0)])
async def test_a_disarm_in_flight_stops_commanding_and_ends_the_run(
    loaded: Rig, phase: Phase, show_time: float
) -> None:
    """A kill switch, a crash or the autopilot's own disarm while the agent streams
    setpoints: it went on streaming (and waited for the show's end) to a disarmed vehicle."""
    agent, fake, clocks, _ = loaded
    await into_show(agent, fake, clocks, start_in=-show_time)
    assert phase_of(agent) is phase
    put_on_reference(agent, fake)
    await tick(agent, clocks, 3)
    n = len(fake.setpoints)
    assert n == 3
    fake.telemetry.armed = False  # in the air: it falls
    await tick(agent, clocks, 10)
    assert phase_of(agent) is Phase.LANDED
    assert len(fake.setpoints) == n  # nothing after the disarm
    assert fake.calls == []  # nor a command to a disarmed vehicle
    last = agent.life.history[-1]
    assert (last.old, last.event) == (phase, "disarmed")
    why = f"disarmed in {phase}, in the air (not commanded)"
    assert last.reason == why
    assert agent.failsafe == why
    assert agent.status().failsafe == why
    assert agent.status().phase == "landed"
    assert agent.done()  # a one-shot agent ends (with a failsafe: exit status 1)


@pytest.mark.parametrize(("height", "landed"), [(0.05, True), (3.0, False)])
async def test_touchdown_without_a_landed_state(rig: Rig, height: float, landed: bool) -> None:
    """An autopilot that sends no EXTENDED_SYS_STATE (landed None): disarmed, low and
    still is a touchdown (the agent waited for one for ever); disarmed up high is not."""
    agent, fake, clocks, _ = rig
    await agent.apply(Land("land"))
    fake.calls.clear()
    fake.telemetry.mode = "land"
    fake.telemetry.landed = None
    fake.telemetry.pos_ned = (0.0, 0.0, -height)
    await tick(agent, clocks, 3)
    assert phase_of(agent) is Phase.LANDING  # still armed
    fake.telemetry.armed = False
    await tick(agent, clocks, 3)
    assert (phase_of(agent) is Phase.LANDED) is landed
    assert agent.done() is landed
    if landed:
        assert agent.life.history[-1].reason.startswith("disarmed, low and still")
        assert agent.failsafe == ""  # a clean landing: exit status 0


@pytest.mark.parametrize("loaded", [_gcs("land", 1.0)], indirect=True)
@pytest.mark.parametrize("phase", [Phase.SHOW, Phase.HOLD])
async def test_lost_gcs_land_lands_once_with_no_setpoint_after_it(rig: Rig, phase: Phase) -> None:
    """The land policy spawned a land, the phase changing only when it ran, on each tick
    until one did: back-to-back ticks (a late loop does not sleep) sent a NAV_LAND each,
    and the tick it was decided on still sent a show setpoint."""
    agent, fake, clocks, link = rig
    if phase is Phase.HOLD:
        await agent.apply(Hold("hold"))
        fake.calls.clear()
    link.up = False
    await tick(agent, clocks, int(agent.cfg.gcs_timeout_s / DT) - 3)
    assert phase_of(agent) is phase  # not before the timeout
    seen = []
    for _ in range(8):  # across the timeout, no await in between: a spawned land waits
        n = len(fake.setpoints)
        clocks.advance(DT)
        agent.tick(DT)
        seen.append((phase_of(agent), len(fake.setpoints) - n))
    assert seen[-1][0] is Phase.LANDING  # decided in the tick, not when a task ran
    first = next(i for i, (p, _) in enumerate(seen) if p is Phase.LANDING)
    assert first > 0  # the ticks before it were still under the old phase
    assert all(sent == 0 for _, sent in seen[first:])  # none on that tick, none after
    await asyncio.sleep(0)
    await tick(agent, clocks, 5)
    assert fake.calls == ["land"]
    assert [tr.event for tr in agent.life.history].count("land") == 1
    assert agent.failsafe == "ground link lost"
    assert phase_of(agent) is Phase.LANDING


async def test_a_pilot_mode_while_landing_is_not_landed_again(rig: Rig) -> None:
    """Landing at the show's end, a pilot switches to position mode: the agent sent its
    land again every 3 s (the "autopilot not landing" retry), taking the vehicle back
    from the pilot each time. Now it stands off, and still sees the touchdown."""
    agent, fake, clocks, _ = rig
    await agent.apply(Land("land"))  # (the show's end, as the autopilot sees it)
    fake.calls.clear()
    fake.telemetry.mode = "manual"
    await tick(agent, clocks, int(10 / DT))
    assert fake.calls == []  # no land, hold or offboard over 10 s
    assert phase_of(agent) is Phase.HOLD
    assert agent.failsafe.startswith("pilot took control in landing")
    fake.telemetry.battery = 0.05  # nor a low-battery land under the pilot
    await tick(agent, clocks, 10)
    assert fake.calls == []
    fake.telemetry.armed, fake.telemetry.landed = False, True
    await tick(agent, clocks)
    assert phase_of(agent) is Phase.LANDED


async def test_fc_link_back_in_a_pilot_mode_does_not_reenter_offboard(rig: Rig) -> None:
    """The link lost mid-show and a pilot in position mode when it returns: the agent
    re-entered offboard, pulling the vehicle back from the pilot."""
    agent, fake, clocks, _ = rig
    await tick(agent, clocks, 2)
    n = len(fake.setpoints)
    fake.ok = False
    await tick(agent, clocks, 5)
    fake.ok = True
    fake.telemetry.mode = "manual"
    await tick(agent, clocks, 5)
    await asyncio.sleep(0.3)  # an _enter_offboard would have run by now
    assert fake.calls == []
    assert len(fake.setpoints) == n
    assert phase_of(agent) is Phase.HOLD
    # A GCS command gives the agent the vehicle back.
    await agent.apply(Land("land-1"))
    assert fake.calls == ["land"]
