"""Persistence across a GCS restart, and a broker restart mid-show."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from companion.ground_link import Abort, Land
from gcs.broker import free_port
from gcs.settings import BrokerUrl
from tests.support.agents import agents_at_homes, running_agents
from tests.support.gcs import gcs_client, settings_for, wait_fleet
from tests.support.shows import grid_bytes
from tests.support.timing import slow

N = 4

pytestmark = [pytest.mark.broker, pytest.mark.network, pytest.mark.timeout(60)]


async def _loaded_and_started(client: Any, data: bytes) -> tuple[str, float]:
    sid = (await client.post("/shows", content=data)).json()["id"]
    await wait_fleet(client, N, lambda v: v["online"] and v["pos"] is not None)
    assert (await client.post(f"/shows/{sid}/load")).json()["delivery"]["complete"]
    await wait_fleet(client, N, lambda v: v["state"] == "loaded")
    r = await client.post(f"/shows/{sid}/start", json={"in_s": 60})
    assert r.status_code == 200, r.text
    return sid, r.json()["start_at"]


async def test_gcs_restart_keeps_everything(any_broker: Any, make_gcs: Callable[..., Any]) -> None:
    data = grid_bytes(N)
    agents = agents_at_homes(data)
    async with running_agents(agents, any_broker.port):
        async with make_gcs(any_broker.port) as client:
            sid, start_at = await _loaded_and_started(client, data)
            assignment = (await client.get(f"/shows/{sid}")).json()
        async with make_gcs(any_broker.port) as client:  # same DB, new app
            shows = (await client.get("/shows")).json()
            assert [s["id"] for s in shows] == [sid]
            assert shows[0]["loaded"]
            assert shows[0]["sha256"] == assignment["sha256"]
            gcs = client._transport.app.state.gcs
            plan = await gcs.plan()
            assert plan.show_id == sid
            assert plan.start_at == pytest.approx(start_at)
            assert sorted(plan.assignment.values()) == [a.sysid for a in agents]
            # the loaded show cannot be deleted, another cannot be loaded mid-show
            assert (await client.delete(f"/shows/{sid}")).status_code == 409
            assert (await client.post(f"/shows/{sid}/load")).status_code == 409
            await wait_fleet(client, N, lambda v: v["online"])
            r = await client.post("/fleet/abort")
            assert r.json()["complete"], r.json()
        # agents got one LoadShow each: the re-published retained assignment was re-acked
        assert all(a.kinds().count("LoadShow") == 1 for a in agents)
        assert all(isinstance(a.received[-1], Abort) for a in agents)


async def test_broker_restart(broker: Any, make_gcs: Callable[..., Any]) -> None:
    if not hasattr(broker, "proc"):
        pytest.skip("amqtt 0.12 shutdown hangs while clients are connected: Mosquitto only")
    data = grid_bytes(N)
    agents = agents_at_homes(data)
    async with make_gcs(broker.port) as client, running_agents(agents, broker.port):
        sid, _ = await _loaded_and_started(client, data)
        gcs = client._transport.app.state.gcs
        before = gcs.link.connects
        await broker.restart()
        async with asyncio.timeout(slow(15)):
            while gcs.link.connects == before or not all(  # noqa: ASYNC110
                a.link and a.link.connected for a in agents
            ):
                await asyncio.sleep(0.05)
        r = await client.post("/fleet/land")
        assert r.json()["complete"], r.json()
        assert all(isinstance(a.received[-1], Land) for a in agents)
        # the retained show is back on the broker (a fresh agent would get it)
        assert (await client.get(f"/shows/{sid}")).json()["loaded"]
        assert json.loads(data)["drones"] == N


async def test_embedded_gcs_restart_is_no_new_load(tmp_path: Path) -> None:
    """``skyform gcs`` as run at the field (embedded broker) restarted mid-show: the plan
    it re-publishes keeps its assignments' ack ids, so each agent answers its earlier
    answer instead of taking it for a new load. With fresh ids, the embedded broker's
    retained show (handed over after the assignment on reconnect) made every agent load
    its show again, or, in the air, log a refused load."""
    port = free_port()
    settings = replace(
        settings_for(port, tmp_path / "gcs.sqlite"), mqtt=BrokerUrl(port=port, embedded=True)
    )
    data = grid_bytes(N)
    agents = agents_at_homes(data)
    async with running_agents(agents, port):
        async with gcs_client(settings) as client:
            sid, start_at = await _loaded_and_started(client, data)
            ids = dict(client._transport.app.state.gcs._assign_ids)
            assert sorted(ids) == sorted(a.sysid for a in agents)
        for a in agents:
            a.phase = "show"  # flying through the restart
        async with gcs_client(settings) as client:
            gcs = client._transport.app.state.gcs
            assert gcs._assign_ids == ids
            # the old broker's shutdown may hang its 5 s while agents are connected, and
            # their reconnect backoff has grown to 5 s by then
            await wait_fleet(client, N, lambda v: v["online"], timeout_s=30.0)
            await asyncio.sleep(slow(1.0))  # the re-published retained messages reach the agents
            assert all(a.kinds().count("LoadShow") == 1 for a in agents), [
                a.kinds() for a in agents
            ]
            assert all(a.link is not None and a.link._assign_id == ids[a.sysid] for a in agents)
            plan = await gcs.plan()
            assert (plan.show_id, plan.start_at) == (sid, start_at)
            r = await client.post("/fleet/land")
            assert r.json()["complete"], r.json()
