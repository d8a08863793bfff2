"""Agents against SimFleet vehicles over real loopback UDP."""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path

import numpy as np
import pytest

from companion.agent import run_agents
from companion.lifecycle import Phase
from shared.show import compile_show, parse_show
from sim.sitl import Flavour, SimFleet
from tests.companion.helpers import fleet_config, make_agent
from tests.support.shows import SHOW_RGB, short_show
from tests.support.timing import slow

# MAVSDK discovers the vehicle and its state (from 1 Hz heartbeats) more slowly.
LEAD_S = {"pymavlink": 3.0, "mavsdk": 4.5}
pytestmark = [pytest.mark.network, pytest.mark.timeout(45)]


WIND = "light"  # steady 3 m/s from the west, shear, light turbulence, 1.5 m/s gusts
BAND_M = 0.15  # |RMS tracking error, SITL flight − fast rehearsal| after the first quarter


@pytest.fixture(scope="module")
def rehearsal_rms() -> float:
    """Slot 1's RMS tracking error in the fast rehearsal of the same show and wind."""
    from shared.show.load import parse_show
    from sim.rehearsal import RehearsalConfig, rehearse

    show = short_show(5.0)
    r = rehearse(parse_show(show), RehearsalConfig(wind=WIND))
    e = np.linalg.norm(r.positions[:, 0] - r.planned[:, 0], axis=-1)
    return float(np.sqrt(np.mean(e[r.times >= 5.0 / 4] ** 2)))


@pytest.mark.parametrize(
    ("api", "flavour"),
    [
        ("pymavlink", Flavour.PX4),
        ("pymavlink", Flavour.ARDUPILOT),
        ("mavsdk", Flavour.PX4),
        ("mavsdk", Flavour.ARDUPILOT),
    ],
)
async def test_one_agent_flies_and_lands(
    api: str, flavour: Flavour, rehearsal_rms: float, tmp_path: Path
) -> None:
    show = short_show(5.0)
    async with SimFleet(fleet_config(show, flavour, wind=WIND)) as fleet:
        agent, _link = make_agent(fleet.api_ports[0], 1, show, LEAD_S[api], api, log_dir=tmp_path)
        async with asyncio.timeout(slow(30)):
            code = await agent.run()
        phases = [str(t.new) for t in agent.life.history]
        assert phases[-1] == "landed", phases
        for p in ("preflight", "armed", "takeoff", "show", "landing"):
            assert p in phases
        assert code == 0, agent.stats.failsafes
        assert agent.fc.handshakes == 1
        assert str(agent.fc.flavour) == str(flavour)
        err = np.asarray(agent.stats.track_err)
        assert err.size > 100
        rms = float(np.sqrt(np.mean(err[len(err) // 4 :] ** 2)))
        assert rms < 0.6
        assert abs(rms - rehearsal_rms) < BAND_M, (rms, rehearsal_rms)
        assert not fleet.vehicles[0].armed
        assert agent.stats.max_setpoint_xy <= 8.0 + 1e-9
        if api == "pymavlink":
            assert (tmp_path / "agent-1.tlog").stat().st_size > 1000
            r, g, b = SHOW_RGB  # the agent drove the show's LED colour (LED_CONTROL)
            assert fleet.vehicles[0].led_rgb == r << 16 | g << 8 | b
        assert (tmp_path / "agent-1.control.csv").stat().st_size > 1000


@pytest.mark.parametrize("heading", [90.0, -30.0])
async def test_a_show_frame_turned_from_north_is_flown_turned(heading: float) -> None:
    """A show whose x axis is ``heading`` clockwise from north (origin.heading_deg): the
    leader's 4 m leg along that axis is flown along that true bearing, and the agent's
    own position is the truth turned back into the show frame (the autopilot's NED is
    north-aligned whatever the show's heading)."""
    doc = json.loads(short_show(5.0, drones=1))
    doc["origin"] = {"lat": 47.0, "lon": 8.0, "alt_amsl": 400.0, "heading_deg": heading}
    show = json.dumps(doc)
    axes = compile_show(parse_show(show)).axes
    async with SimFleet(fleet_config(show)) as fleet:
        agent, _ = make_agent(fleet.api_ports[0], 1, show, LEAD_S["pymavlink"])
        seen: list[tuple[np.ndarray, np.ndarray]] = []

        async def watch() -> None:
            while agent.life.phase is not Phase.SHOW:  # noqa: ASYNC110
                await asyncio.sleep(0.05)
            while agent.life.phase is Phase.SHOW:
                st = agent.own_state()
                if st is not None:
                    seen.append((fleet.positions()[0], st[0]))
                await asyncio.sleep(0.1)

        async with asyncio.timeout(slow(30)), asyncio.TaskGroup() as tg:
            tg.create_task(watch())
            r = tg.create_task(agent.run())
        assert r.result() == 0
    truth = np.array([t for t, _ in seen])  # north-aligned: x north, y east
    own = np.array([o for _, o in seen])  # the agent's, show frame
    assert len(seen) > 20
    leg = truth[-1, :2] - truth[0, :2]
    h = np.radians(heading)
    assert np.linalg.norm(leg - 4.0 * np.array([np.cos(h), np.sin(h)])) < 1.0, leg
    assert np.abs(axes.from_north(truth) - own).max() < 0.3


async def test_three_agents_keep_formation_and_survive_a_dead_neighbour() -> None:
    show = short_show(duration=6.0)
    async with SimFleet(fleet_config(show)) as fleet:
        made = [make_agent(fleet.api_ports[i], i + 1, show, 3.0) for i in range(3)]
        agents = [a for a, _ in made]
        alive_after: list[list[bool]] = []

        async def kill_third() -> None:
            while agents[2].life.phase is not Phase.SHOW or (agents[2].show_time() or 0) < 2:  # noqa: ASYNC110
                await asyncio.sleep(0.05)
            agents[2].nlink.paused = True  # type: ignore[union-attr]  # it goes silent
            await asyncio.sleep(1.5)
            a0 = agents[0]
            assert a0.show is not None
            alive_after.append(a0.show.table.alive(a0.mono()))

        async def watch() -> list[float]:
            spreads = []
            while not all(a.life.phase is Phase.SHOW for a in agents):  # noqa: ASYNC110
                await asyncio.sleep(0.05)
            while agents[0].life.phase is Phase.SHOW:
                p = fleet.positions()
                spreads.append(float(np.linalg.norm(p[0] - p[1])))
                await asyncio.sleep(0.1)
            return spreads

        async with asyncio.timeout(slow(35)), asyncio.TaskGroup() as tg:
            tg.create_task(kill_third())
            w = tg.create_task(watch())
            r = tg.create_task(run_agents(agents))
        assert r.result() == [0, 0, 0]
        spreads = np.asarray(w.result())
        assert np.all(np.abs(spreads[5:] - 3.0) < 0.6), spreads  # the planned 3 m spacing
        # Neighbours were heard, then the silent one dropped from the sums.
        a0 = agents[0]
        assert a0.nlink is not None
        assert a0.nlink.accepted > 100
        assert alive_after == [[True, False]]
        assert a0.show is not None
        assert all(not v.armed for v in fleet.vehicles)
        # Forged, foreign and replayed packets were counted, none accepted.
        assert sum(a0.show.table.rejected.values()) == 0


async def test_garbage_and_replays_are_counted_and_ignored() -> None:
    from companion.neighbours import NeighbourLink, NeighbourTable, Peer
    from shared.neighbour_packet import NeighbourPacket, encode

    table = NeighbourTable([2], np.array([1.0]), 1.0)
    link = NeighbourLink(table, b"k" * 32, 9, monotonic=lambda: 0.0)
    link.set_peers({2: Peer(2, 2, "127.0.0.1", 1)})
    good = encode(NeighbourPacket(2, 9, 1, 0.5, (1, 2, 3), (0, 0, 0)), b"k" * 32)
    link.on_datagram(good)
    link.on_datagram(good)  # replay
    link.on_datagram(b"\x00" * 10)
    link.on_datagram(encode(NeighbourPacket(2, 9, 2, 0.6, (9, 9, 9), (0, 0, 0)), b"bad"))
    link.on_datagram(encode(NeighbourPacket(2, 8, 3, 0.7, (9, 9, 9), (0, 0, 0)), b"k" * 32))
    assert link.accepted == 1
    assert table.entries[2].pkt.pos == (1.0, 2.0, 3.0)
    assert table.rejected == {"replayed or too old": 1, "size": 1, "tag": 1, "foreign show": 1}


async def test_a_restarted_neighbour_is_heard_again_but_replays_are_not() -> None:
    """A neighbour's agent restarted mid-show sends from sequence 1 again: its fresh
    packets (newer show time) are taken at once; old packets replayed stay refused."""
    from companion.neighbours import NeighbourLink, NeighbourTable, Peer
    from shared.neighbour_packet import NeighbourPacket, encode

    key = b"k" * 32
    table = NeighbourTable([2], np.array([1.0]), 1.0)
    link = NeighbourLink(table, key, 9, monotonic=lambda: 0.0)
    link.set_peers({2: Peer(2, 2, "127.0.0.1", 1)})
    old = [
        encode(NeighbourPacket(2, 9, k, 0.02 * k, (k, 0, 0), (0, 0, 0)), key) for k in range(1, 501)
    ]
    for p in old:
        link.on_datagram(p)
    assert link.accepted == 500
    link.on_datagram(old[10])  # a replay of an old packet: far behind, and an old time
    assert link.accepted == 500
    link.on_datagram(encode(NeighbourPacket(2, 9, 1, 12.0, (7, 7, 7), (0, 0, 0)), key))
    assert link.accepted == 501  # restarted: sequence 1, show time 12 s > 10 s
    assert table.entries[2].pkt.pos == (7.0, 7.0, 7.0)
    link.on_datagram(old[-1])  # its last packet before the restart, replayed
    link.on_datagram(encode(NeighbourPacket(2, 9, 2, 12.02, (8, 8, 8), (0, 0, 0)), key))
    assert link.accepted == 502  # the restarted sequence goes on
    assert table.rejected == {"replayed or too old": 2}


@pytest.mark.parametrize("api", ["pymavlink", "mavsdk"])
async def test_status_carries_the_autopilots_geodetic_fix(api: str) -> None:
    """What the GCS assigns slots from: the agent reports where its vehicle is on the globe
    (pymavlink: GLOBAL_POSITION_INT; MAVSDK: its home moved by the local position)."""
    from shared.geodesy import GeoOrigin, local_to_geodetic

    show = short_show(5.0)
    origin = GeoOrigin(47.3977, 8.5456, 488.0)
    async with SimFleet(fleet_config(show, origin=origin)) as fleet:
        agent, _ = make_agent(fleet.api_ports[1], 2, show, 30.0, api)
        task = asyncio.create_task(agent.run())
        try:
            async with asyncio.timeout(slow(15)):
                while agent.status().geo is None:  # noqa: ASYNC110
                    await asyncio.sleep(0.1)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        lat, lon, alt = agent.status().geo  # type: ignore[misc]
        want = local_to_geodetic(origin, fleet.positions()[1])
        north, east = (lat - float(want[0])) * 111_000, (lon - float(want[1])) * 75_000
        assert abs(north) < 0.05
        assert abs(east) < 0.05
        assert abs(alt - float(want[2])) < 0.05
