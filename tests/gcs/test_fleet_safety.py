"""Safety of the fleet commands against a real broker, the real app and the agents' real
MqttLink: a stop overtakes a start still being re-sent, a start needs every vehicle on its
current slot and assignment, a command the broker queued for an offline agent does not fire
when it comes back, an abort ends the show for the load guard, and an agent's link counts
as connected only while the GCS is there."""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
from collections.abc import AsyncIterator, Callable
from typing import Any

import aiomqtt
import pytest

from companion.ground_link import GroundCommand, StartAt
from gcs.acks import AckTracker
from gcs.fleet import FleetRegistry
from gcs.mqtt import FleetLink
from gcs.settings import BrokerUrl
from shared.fleet_protocol import Presence, Topics
from shared.show.generate import generate
from tests.support.agents import SimAgent, running_agents
from tests.support.gcs import wait_fleet
from tests.support.shows import grid_bytes
from tests.support.timing import slow

pytestmark = [pytest.mark.broker, pytest.mark.network, pytest.mark.timeout(60)]

N = 4


def agents_for(first: int = 21) -> list[SimAgent]:
    return [SimAgent(first + k, pos=(float(k), 0.0, 0.0)) for k in range(N)]


def slots_of(agents: list[SimAgent]) -> dict[str, int]:
    return {str(i + 1): a.sysid for i, a in enumerate(agents)}


async def loaded(client: Any, agents: list[SimAgent], sid: str) -> None:
    r = await client.post(f"/shows/{sid}/load", json={"assignment": slots_of(agents)})
    assert r.json()["delivery"]["complete"], r.text
    await wait_fleet(client, N, lambda v: v["state"] == "loaded" and v["show_id"] == sid)


async def uploaded_and_loaded(client: Any, agents: list[SimAgent]) -> str:
    """Upload a grid show of N drones, wait for ``agents`` online, load it onto them: its id."""
    sid: str = (await client.post("/shows", content=grid_bytes(N))).json()["id"]
    await wait_fleet(client, N, lambda v: v["online"])
    await loaded(client, agents, sid)
    return sid


def drop_first_start(agent: SimAgent) -> asyncio.Event:
    """The radio loses the first copy of the next start for ``agent``; the event is set
    when it has."""
    link = agent.link
    assert link is not None
    dropped = asyncio.Event()
    real = link._on_command

    async def lossy(cmd: Any) -> None:
        if cmd.kind == "start" and not dropped.is_set():
            dropped.set()
            return
        await real(cmd)

    link._on_command = lossy  # type: ignore[method-assign,assignment]
    return dropped


def after(kinds: list[str], first: str) -> list[str]:
    return kinds[kinds.index(first) + 1 :] if first in kinds else []


async def test_stop_overtakes_a_start_still_being_resent(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A vehicle that missed the start's first copy gets the abort and never the start
    after it (it would fly alone); a per-vehicle land does the same for that vehicle only,
    and a fleet-wide abort calls off a start still waiting for its turn."""
    agents = agents_for()
    lossy = agents[1]
    async with (
        make_gcs(any_broker.port, retry_s=0.5, ack_timeout_s=4.0) as client,
        running_agents(agents, any_broker.port),
    ):
        sid = await uploaded_and_loaded(client, agents)

        # fleet-wide abort while the start is being re-sent to the vehicle that lost it
        dropped = drop_first_start(lossy)
        start = asyncio.create_task(client.post(f"/shows/{sid}/start", json={"in_s": 30}))
        await dropped.wait()
        r = await client.post("/fleet/abort")
        assert r.json()["complete"], r.json()
        delivery = (await start).json()["delivery"]
        # the lossy one, and any the first round had not reached yet when the abort came
        assert lossy.sysid in delivery["cancelled"]
        assert sorted(delivery["acked"] + delivery["cancelled"]) == [a.sysid for a in agents]
        assert not delivery["complete"]
        assert "StartAt" not in lossy.kinds()
        for a in agents:  # nobody got a start after the abort
            assert "StartAt" not in after(a.kinds(), "Abort"), (a.sysid, a.kinds())

        # a land for one vehicle cancels the start for that one; the others start
        for a in agents:
            a.phase = "loaded"
        await wait_fleet(client, N, lambda v: v["state"] == "loaded")
        dropped = drop_first_start(lossy)
        start = asyncio.create_task(client.post(f"/shows/{sid}/start", json={"in_s": 30}))
        await dropped.wait()
        assert (await client.post(f"/fleet/{lossy.sysid}/land")).json()["complete"]
        r = await start
        assert r.status_code == 200, r.text
        delivery = r.json()["delivery"]
        assert delivery["cancelled"] == [lossy.sysid]
        assert delivery["acked"] == sorted(a.sysid for a in agents if a is not lossy)
        assert lossy.kinds() == ["LoadShow", "Abort", "Land"]

        # a start queued behind the GCS's lock when a fleet-wide stop comes is called off
        for a in agents:
            a.phase = "loaded"
        await wait_fleet(client, N, lambda v: v["state"] == "loaded")
        before = [len(a.received) for a in agents]
        svc = client._transport.app.state.gcs
        async with svc._lock:  # as if a load were still delivering
            start = asyncio.create_task(client.post(f"/shows/{sid}/start", json={"in_s": 30}))
            while not svc._starts:  # noqa: ASYNC110
                await asyncio.sleep(0.01)
            assert (await client.post("/fleet/hold")).json()["complete"]
        r = await start
        assert r.status_code == 409, r.text
        assert "called off" in r.text
        for a, n in zip(agents, before, strict=True):
            assert a.kinds()[n:] == ["Hold"]


def drop_first(agent: SimAgent, kind: str) -> asyncio.Event:
    """The radio loses the first copy of the next ``kind`` command for ``agent``; the
    event is set when it has."""
    link = agent.link
    assert link is not None
    dropped = asyncio.Event()
    real = link._on_command

    async def lossy(cmd: Any) -> None:
        if cmd.kind == kind and not dropped.is_set():
            dropped.set()
            return
        await real(cmd)

    link._on_command = lossy  # type: ignore[method-assign,assignment]
    return dropped


async def test_a_later_stop_overtakes_an_earlier_one_still_being_resent(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A vehicle that missed a fleet-wide hold's first copy gets the land sent after it and
    then no re-sent hold (it would stop descending and hover while the land reads acked);
    a per-vehicle command overtakes a fleet-wide one for that vehicle only."""
    agents = agents_for(51)
    lossy = agents[2]
    others = sorted(a.sysid for a in agents if a is not lossy)
    async with (
        make_gcs(any_broker.port, retry_s=0.5, ack_timeout_s=4.0) as client,
        running_agents(agents, any_broker.port),
    ):
        await wait_fleet(client, N, lambda v: v["online"])
        dropped = drop_first(lossy, "hold")
        hold = asyncio.create_task(client.post("/fleet/hold"))
        await dropped.wait()
        r = await client.post("/fleet/land")
        assert r.json()["complete"], r.json()
        delivery = (await hold).json()
        assert lossy.sysid in delivery["cancelled"], delivery
        assert sorted(delivery["acked"] + delivery["cancelled"]) == [a.sysid for a in agents]
        assert lossy.kinds() == ["Land"]
        for a in agents:  # nobody got the hold after the land
            assert "Hold" not in after(a.kinds(), "Land"), (a.sysid, a.kinds())

        dropped = drop_first(lossy, "abort")
        abort = asyncio.create_task(client.post("/fleet/abort"))
        await dropped.wait()
        assert (await client.post(f"/fleet/{lossy.sysid}/rtl")).json()["complete"]
        delivery = (await abort).json()
        assert delivery["cancelled"] == [lossy.sysid], delivery
        assert delivery["acked"] == others
        assert lossy.kinds() == ["Land", "Rtl"]


async def test_stops_are_ordered_by_arrival_not_by_when_they_are_ready(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A hold that arrives first but reads the plan last is overtaken by the land that
    arrived after it: the land is what every vehicle runs last."""
    agents = agents_for(71)
    async with make_gcs(any_broker.port) as client, running_agents(agents, any_broker.port):
        await wait_fleet(client, N, lambda v: v["online"])
        svc = client._transport.app.state.gcs
        real_plan = svc.plan
        slow = asyncio.Event()

        async def plan() -> Any:
            if not slow.is_set():  # the first caller (the hold) is slow to read it
                slow.set()
                await asyncio.sleep(0.5)
            return await real_plan()

        svc.plan = plan
        hold = asyncio.create_task(client.post("/fleet/hold"))
        await slow.wait()
        r = await client.post("/fleet/land")
        assert r.json()["complete"], r.json()
        delivery = (await hold).json()
        assert delivery["cancelled"] == [a.sysid for a in agents], delivery
        assert all(a.kinds() == ["Land"] for a in agents), [a.kinds() for a in agents]


async def registry_says(svc: Any, agents: list[SimAgent], state: str) -> None:
    """Wait until the GCS's live table (not the cached GET /fleet body) has ``state``."""
    async with asyncio.timeout(slow(10)):
        while any(svc.registry.get(a.sysid).state != state for a in agents):  # noqa: ASYNC110
            await asyncio.sleep(0.02)


async def test_a_started_show_is_not_started_again(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A second start while the first stands (a double click on the dashboard: the second
    request passes the readiness check on telemetry sampled before the vehicles took the
    first) is refused: the start time stays the one the vehicles fly, and no vehicle gets
    another (one that missed the first would fly at its own time). A start every vehicle
    refused starts nothing: its time is not kept, and a start may be given again."""
    agents = agents_for(61)
    async with make_gcs(any_broker.port) as client, running_agents(agents, any_broker.port):
        sid = await uploaded_and_loaded(client, agents)
        svc = client._transport.app.state.gcs
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 60})
        assert r.json()["delivery"]["complete"], r.text
        first = r.json()["start_at"]
        for a in agents:  # what the GCS still sees for a moment after the acks
            a.phase = "loaded"
        await registry_says(svc, agents, "loaded")
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 120})
        assert r.status_code == 409, r.text
        assert "already started" in r.text
        assert (await svc.plan()).start_at == pytest.approx(first)
        assert all(a.kinds() == ["LoadShow", "StartAt"] for a in agents)

        assert (await client.post("/fleet/abort")).json()["complete"]
        for a in agents:
            a.phase = "loaded"
            assert a.link is not None
            real = a.link._on_command

            async def refuse(cmd: Any, link: Any = a.link, real: Any = real) -> None:
                if cmd.kind == "start":
                    await link.ack(cmd.id, False, "pre-flight failed")
                    return
                await real(cmd)

            a.link._on_command = refuse  # type: ignore[method-assign]
        await registry_says(svc, agents, "loaded")
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 60})
        assert r.status_code == 200, r.text
        assert sorted(r.json()["delivery"]["refused"]) == [str(a.sysid) for a in agents]
        assert (await svc.plan()).start_at is None
        for a in agents:
            del a.link._on_command  # type: ignore[union-attr]
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 60})
        assert r.json()["delivery"]["complete"], r.text


async def test_a_hold_before_anybody_armed_lets_the_show_start_again(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A fleet-wide hold in the countdown, every vehicle still on the ground waiting to
    arm, calls the start off on each (back to loaded): the GCS forgets the start time, so
    the operator may start again. One vehicle already past that keeps the start standing."""
    agents = agents_for(71)
    for a in agents:
        a.start_phase = "preflight"
    async with make_gcs(any_broker.port) as client, running_agents(agents, any_broker.port):
        sid = await uploaded_and_loaded(client, agents)
        svc = client._transport.app.state.gcs
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 120})
        assert r.json()["delivery"]["complete"], r.text
        held = (await client.post("/fleet/hold")).json()
        assert held["complete"], held
        assert (await svc.plan()).start_at is None
        await registry_says(svc, agents, "loaded")
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 90})
        assert r.status_code == 200, r.text
        assert r.json()["delivery"]["complete"], r.text
        second = (await svc.plan()).start_at
        assert second == pytest.approx(r.json()["start_at"])

        agents[0].phase = "armed"  # this one armed before the hold reached it
        assert (await client.post("/fleet/hold")).json()["complete"]
        assert (await svc.plan()).start_at == pytest.approx(second)


async def test_start_needs_every_vehicle_on_its_current_assignment(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """A re-load one vehicle missed: with new slots, two vehicles report one slot; with the
    same slots, it still holds the old assignment (and neighbour key). Neither may start."""
    agents = agents_for()
    async with (
        make_gcs(any_broker.port, ack_timeout_s=1.0) as client,
        running_agents(agents, any_broker.port),
    ):
        sid = await uploaded_and_loaded(client, agents)
        deaf, other, third = agents[0], agents[1], agents[2]

        async def ignore(client: Any, payload: Any) -> None:
            return None

        assert deaf.link is not None
        assert third.link is not None
        deaf.link._on_assign = ignore  # type: ignore[method-assign]
        swapped = slots_of(agents)
        swapped["1"], swapped["2"] = other.sysid, deaf.sysid
        r = await client.post(f"/shows/{sid}/load", json={"assignment": swapped})
        assert r.json()["delivery"]["missing"] == [deaf.sysid]
        await wait_fleet(client, 1, lambda v: v["sysid"] == other.sysid and v["slot"] == 1)
        fleet = {v["sysid"]: v for v in (await client.get("/fleet")).json()}
        assert fleet[deaf.sysid]["slot"] == fleet[other.sysid]["slot"] == 1
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 30})
        assert r.status_code == 409, r.text
        assert list(r.json()["detail"]["not_ready"]) == [str(deaf.sysid)]
        assert "slot 1" in r.json()["detail"]["not_ready"][str(deaf.sysid)]

        # the first mapping again, which another vehicle misses: its slot is right, its
        # assignment (the neighbour key the others sign with) is not
        del deaf.link._on_assign
        third.link._on_assign = ignore  # type: ignore[method-assign]
        r = await client.post(f"/shows/{sid}/load", json={"assignment": slots_of(agents)})
        assert r.json()["delivery"]["missing"] == [third.sysid]
        await wait_fleet(
            client,
            2,
            lambda v: (v["sysid"], v["slot"]) in {(deaf.sysid, 1), (other.sysid, 2)},
        )
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 30})
        assert r.status_code == 409, r.text
        assert list(r.json()["detail"]["not_ready"]) == [str(third.sysid)]
        assert "assignment" in r.json()["detail"]["not_ready"][str(third.sysid)]
        assert not any(isinstance(c, StartAt) for a in agents for c in a.received)


async def test_commands_queued_while_offline_do_not_fire_on_reconnect(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """The broker keeps the QoS 1 commands sent to an offline agent (persistent session)
    and hands them over when it reconnects; past their expiry the agent acks them
    'expired' and runs none, while the retained show and assignment still reach it."""
    data = json.dumps(generate("grid", 2)).encode()  # slot 2's vehicle never shows up
    agents = [SimAgent(31, (0.0, 0.0, 0.0), clock_bound_s=0.0)]
    async with (
        make_gcs(any_broker.port, ack_timeout_s=0.5, retry_s=0.2) as client,
        aiomqtt.Client("127.0.0.1", any_broker.port) as watcher,
    ):
        await watcher.subscribe(Topics.vehicle(31, "ack"), 1)
        sid = (await client.post("/shows", content=data)).json()["id"]
        async with running_agents(agents, any_broker.port):  # the session is made here
            await wait_fleet(client, 1, lambda v: v["online"])
            r = await client.post(f"/shows/{sid}/load", json={"assignment": {"1": 31, "2": 32}})
            assert r.json()["delivery"]["acked"] == [31]
        for kind in ("land", "abort"):  # the agent is gone: both go unanswered
            r = await client.post(f"/fleet/31/{kind}")
            assert r.json()["missing"] == [31]
        await asyncio.sleep(0.1)  # past the expiry (the deliveries waited for it)

        back = SimAgent(31, (0.0, 0.0, 0.0), clock_bound_s=0.0)
        acks: dict[str, list[dict[str, Any]]] = {"land": [], "abort": [], "load": []}
        async with running_agents([back], any_broker.port):
            async with asyncio.timeout(slow(10)):
                async for msg in watcher.messages:
                    ack = json.loads(bytes(msg.payload))
                    acks[ack["id"].split("-")[0]].append(ack)
                    # the first agent's load ack, then the returning one's
                    if acks["land"] and acks["abort"] and len(acks["load"]) == 2:
                        break
            # every queued copy (the GCS re-sent each until its deadline) is answered so
            assert {(a["ok"], a["detail"]) for a in acks["land"]} == {(False, "expired")}
            assert {(a["ok"], a["detail"]) for a in acks["abort"]} == {(False, "expired")}
            assert acks["load"][1]["ok"] is True  # the retained assignment, as before
            assert back.kinds() == ["LoadShow"]
            # a command sent now still runs
            assert (await client.post("/fleet/31/hold")).json()["acked"] == [31]
            assert back.kinds() == ["LoadShow", "Hold"]


async def test_abort_ends_the_show_and_start_times_are_bounded(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """After a fleet-wide abort another show can be loaded (the aborted one's planned end
    no longer blocks it), and a start time years ahead (a typo) is refused."""
    agents = agents_for()
    async with make_gcs(any_broker.port) as client, running_agents(agents, any_broker.port):
        sid = (await client.post("/shows", content=grid_bytes(N))).json()["id"]
        other = (await client.post("/shows", content=grid_bytes(N))).json()["id"]
        await wait_fleet(client, N, lambda v: v["online"])
        await loaded(client, agents, sid)
        r = await client.post(f"/shows/{sid}/start", json={"at": "2926-01-01T21:00:00+00:00"})
        assert r.status_code == 422
        assert "24 h" in r.text
        assert all(len(a.received) == 1 for a in agents)
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 30})
        assert r.status_code == 200, r.text
        r = await client.post(f"/shows/{other}/load", json={"assignment": slots_of(agents)})
        assert r.status_code == 409  # the show is on
        assert (await client.post("/fleet/abort")).json()["complete"]
        r = await client.post(f"/shows/{other}/load", json={"assignment": slots_of(agents)})
        assert r.status_code == 200, r.text
        assert r.json()["delivery"]["complete"]


class _CrashingGcs:
    """A GCS's broker connection (its client, will included) that dies without a word."""

    def __init__(self, port: int) -> None:
        link = FleetLink(
            BrokerUrl(port=port, embedded=False),
            FleetRegistry(now=lambda: 0.0),
            AckTracker(),
            client_id="crashing-gcs",
        )
        self.client = link._make_client()

    @contextlib.asynccontextmanager
    async def online(self) -> AsyncIterator[None]:
        with contextlib.suppress(aiomqtt.MqttError):
            async with self.client as c:
                await c.publish(Topics.gcs_presence, Presence(online=True).encode(), 1, True)
                yield

    def crash(self) -> None:
        sock = self.client._client.socket()
        assert isinstance(sock, socket.socket)
        sock.shutdown(socket.SHUT_RDWR)  # no DISCONNECT: the broker sends the will


async def wait_connected(agent: SimAgent, state: bool) -> None:
    async with asyncio.timeout(slow(10)):
        while not (agent.link is not None and agent.link.connected is state):  # noqa: ASYNC110
            await asyncio.sleep(0.02)


async def test_agent_link_is_connected_only_while_the_gcs_is_online(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """The broker up is not the GCS up: a crashed GCS (its last will) and a stopped one
    both make the agent's link report not connected, so its lost-GCS policy can act."""
    agent = SimAgent(41, (0.0, 0.0, 0.0))
    received: list[GroundCommand] = agent.received
    async with running_agents([agent], any_broker.port):
        async with asyncio.timeout(slow(10)):
            while agent.link is None or agent.link._client is None:  # noqa: ASYNC110
                await asyncio.sleep(0.02)
        assert not agent.link.connected  # on the broker, no GCS heard from yet
        async with make_gcs(any_broker.port) as client:
            await wait_connected(agent, True)
            await wait_fleet(client, 1, lambda v: v["online"])
            assert (await client.post("/fleet/41/hold")).json()["acked"] == [41]
        await wait_connected(agent, False)  # the GCS stopped

        gcs = _CrashingGcs(any_broker.port)
        async with gcs.online():
            await wait_connected(agent, True)
            gcs.crash()
            await wait_connected(agent, False)
    assert [type(c).__name__ for c in received] == ["Hold"]
