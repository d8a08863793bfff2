"""Upload → load → start → land against a real Mosquitto and the embedded amqtt broker."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Callable
from typing import Any

import pytest

from companion.ground_link import Land, LoadShow, StartAt
from shared.geodesy import GeoOrigin, local_to_geodetic
from shared.show import compile_show, parse_show
from shared.show.generate import generate
from tests.support.agents import SimAgent, agents_at_homes, running_agents
from tests.support.gcs import wait_fleet
from tests.support.shows import grid_bytes
from tests.support.timing import slow

pytestmark = [pytest.mark.broker, pytest.mark.network, pytest.mark.timeout(60)]

N = 4


async def test_upload_load_start_land(broker: Any, make_gcs: Callable[..., Any]) -> None:
    data = grid_bytes(N)
    agents = agents_at_homes(data)
    async with make_gcs(broker.port) as client, running_agents(agents, broker.port):
        r = await client.post("/shows", content=data, headers={"content-type": "application/json"})
        assert r.status_code == 201, r.text
        show = r.json()
        assert show["drones"] == N
        await wait_fleet(client, N, lambda v: v["online"] and v["pos"] is not None)

        r = await client.post(f"/shows/{show['id']}/load")
        assert r.status_code == 200, r.text
        load = r.json()
        assert load["delivery"]["complete"], load
        assert load["assignment"] == {str(i + 1): 11 + N - 1 - i for i in range(N)}
        for a in agents:
            cmd = a.received[0]
            assert isinstance(cmd, LoadShow)
            assert cmd.slot == int(next(k for k, v in load["assignment"].items() if v == a.sysid))
            assert len(cmd.neighbour_key) == 32
            assert json.loads(cmd.show_json)["drones"] == N

        await wait_fleet(client, N, lambda v: v["state"] == "loaded" and v["show_id"] == show["id"])
        r = await client.post(f"/shows/{show['id']}/start", json={"in_s": 30})
        assert r.status_code == 200, r.text
        assert r.json()["delivery"]["complete"]
        assert all(isinstance(a.received[1], StartAt) for a in agents)

        r = await client.delete(f"/shows/{show['id']}")
        assert r.status_code == 409  # loaded on the fleet

        r = await client.post("/fleet/land")
        assert r.status_code == 200
        assert r.json()["acked"] == sorted(a.sysid for a in agents)
        assert all(isinstance(a.received[-1], Land) for a in agents)

        r = await client.post("/fleet/12/hold")
        assert r.json()["acked"] == [12]
        assert (await client.post("/fleet/99/hold")).status_code == 404


async def test_idle_vehicles_are_assigned_from_their_geodetic_fixes(
    broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """Real agents know no show frame before a show is loaded, so they report no ``pos``:
    the automatic assignment places their autopilots' fixes through the show's origin,
    turned by its heading (90°: a 2 x 2 grid turned onto itself, so ignoring it misassigns)."""
    doc = generate("grid", N)
    doc["origin"] = {"lat": 47.3977, "lon": 8.5456, "alt_amsl": 488.0, "heading_deg": 90.0}
    data = json.dumps(doc).encode()
    cs = compile_show(parse_show(data))
    o = GeoOrigin(47.3977, 8.5456, 488.0)
    lat, lon, alt = local_to_geodetic(o, cs.axes.to_north(cs.homes))
    # standing on the homes in reverse order, as above, each 30 cm off its spot
    agents = [
        SimAgent(11 + k, None, geo=(float(lat[i]) + 2.7e-6, float(lon[i]), float(alt[i])))
        for k, i in enumerate(range(N - 1, -1, -1))
    ]
    async with make_gcs(broker.port) as client, running_agents(agents, broker.port):
        r = await client.post("/shows", content=data, headers={"content-type": "application/json"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        await wait_fleet(client, N, lambda v: v["online"] and v["geo"] is not None)
        assert all(v["pos"] is None for v in (await client.get("/fleet")).json())
        r = await client.post(f"/shows/{sid}/load")
        assert r.status_code == 200, r.text
        assert r.json()["assignment"] == {str(i + 1): 11 + N - 1 - i for i in range(N)}


async def test_start_refused_unless_ready(any_broker: Any, make_gcs: Callable[..., Any]) -> None:
    data = grid_bytes(N)
    agents = agents_at_homes(data)
    agents[0].clock_offset_ms = 400.0  # beyond ±50 ms
    async with make_gcs(any_broker.port) as client, running_agents(agents, any_broker.port):
        sid = (await client.post("/shows", content=data)).json()["id"]
        await wait_fleet(client, N, lambda v: v["online"] and v["pos"] is not None)
        explicit = {str(i + 1): a.sysid for i, a in enumerate(agents)}
        r = await client.post(f"/shows/{sid}/load", json={"assignment": explicit})
        assert r.json()["delivery"]["complete"]
        await wait_fleet(client, N, lambda v: v["state"] == "loaded")
        r = await client.post(f"/shows/{sid}/start", json={"in_s": 10})
        assert r.status_code == 409
        assert list(r.json()["detail"]["not_ready"]) == [str(agents[0].sysid)]
        assert "clock offset" in r.json()["detail"]["not_ready"][str(agents[0].sysid)]
        assert all(len(a.received) == 1 for a in agents)  # nobody was told to start


async def test_load_reports_silent_vehicles(any_broker: Any, make_gcs: Callable[..., Any]) -> None:
    data = grid_bytes(N)
    agents = agents_at_homes(data)[:3]
    async with (
        make_gcs(any_broker.port, ack_timeout_s=1.0) as client,
        running_agents(agents, any_broker.port),
    ):
        sid = (await client.post("/shows", content=data)).json()["id"]
        explicit = {"1": 11, "2": 12, "3": 13, "4": 200}
        r = await client.post(f"/shows/{sid}/load", json={"assignment": explicit})
        body = r.json()
        assert r.status_code == 200
        assert not body["delivery"]["complete"]
        assert body["delivery"]["missing"] == [200]
        assert body["delivery"]["attempts"] >= 2  # re-sent before giving up


async def test_a_load_every_vehicle_refuses_leaves_the_plan_as_it_was(
    any_broker: Any, make_gcs: Callable[..., Any]
) -> None:
    """Vehicles that refuse a load (a real agent in the air does) keep the show they hold: the
    GCS answers 409 and keeps that plan — stored and retained on the broker — so the loaded
    show still starts (storing the refused one would leave a plan whose start every vehicle
    refuses)."""
    import aiomqtt

    from shared.fleet_protocol import Topics

    data = grid_bytes(N)
    doc = json.loads(data)
    doc["name"] = "another show"
    other = json.dumps(doc).encode()
    agents = agents_at_homes(data)
    explicit = {str(i + 1): a.sysid for i, a in enumerate(agents)}
    async with make_gcs(any_broker.port) as client, running_agents(agents, any_broker.port):
        first = (await client.post("/shows", content=data)).json()["id"]
        second = (await client.post("/shows", content=other)).json()["id"]
        await wait_fleet(client, N, lambda v: v["online"])
        r = await client.post(f"/shows/{first}/load", json={"assignment": explicit})
        assert r.json()["delivery"]["complete"], r.text
        for a in agents:
            a.refuse_loads = "cannot load a show now at armed"
        r = await client.post(f"/shows/{second}/load", json={"assignment": explicit})
        assert r.status_code == 409, r.text
        assert f"unchanged (loaded: {first})" in r.json()["detail"]["message"], r.text
        refused = r.json()["detail"]["refused"]
        assert refused == {str(a.sysid): "cannot load a show now at armed" for a in agents}
        loaded = {s["id"]: s["loaded"] for s in (await client.get("/shows")).json()}
        assert loaded == {first: True, second: False}
        # the broker holds the first show and its assignments again, not the second
        retained: dict[str, bytes] = {}
        async with aiomqtt.Client("127.0.0.1", any_broker.port) as sub:
            await sub.subscribe(Topics.show("+"), qos=1)
            await sub.subscribe(Topics.vehicle(agents[0].sysid, "assign"), qos=1)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(slow(1.5)):
                    async for msg in sub.messages:
                        retained[str(msg.topic)] = bytes(msg.payload)  # type: ignore[arg-type]
        assert set(retained) == {Topics.show(first), Topics.vehicle(agents[0].sysid, "assign")}
        assert json.loads(retained[Topics.vehicle(agents[0].sysid, "assign")])["show_id"] == first
        await wait_fleet(client, N, lambda v: v["state"] == "loaded" and v["show_id"] == first)
        r = await client.post(f"/shows/{first}/start", json={"in_s": 30})
        assert r.status_code == 200, r.text
        assert r.json()["delivery"]["complete"]
