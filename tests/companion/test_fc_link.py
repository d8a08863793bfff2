"""The flight-controller link cut and restored mid-show; a SITL clock offset refuses the start.

The cut needs no SITL hook: the test shadows the vehicle's API endpoint's
``datagram_received`` and ``send`` with no-ops on the instance (both directions
dropped, the socket stays bound), then deletes the shadows to restore the link.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import Any

import numpy as np
import pytest

from companion.lifecycle import Event, Phase
from sim.sitl import FleetConfig, SimFleet
from tests.companion.helpers import fleet_config, make_agent
from tests.support.shows import short_show
from tests.support.timing import slow

# MAVSDK discovers the vehicle and its state (from 1 Hz heartbeats) more slowly.
LEAD_S = {"pymavlink": 3.0, "mavsdk": 4.5}
pytestmark = [pytest.mark.network, pytest.mark.timeout(45)]
CUT_S = 2.5


def cut(ep: Any) -> None:
    ep.datagram_received = lambda data, addr: None
    ep.send = lambda msg: None


def restore(ep: Any) -> None:
    del ep.datagram_received
    del ep.send


async def _until(cond: Any, limit_s: float = 10.0) -> None:
    async with asyncio.timeout(slow(limit_s)):
        while not cond():  # noqa: ASYNC110  # poll the agent's state
            await asyncio.sleep(0.02)


@pytest.mark.parametrize("api", ["pymavlink", "mavsdk"])
async def test_fc_link_cut_and_restored(api: str, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="skyform.agent")
    show = short_show(7.0)
    async with SimFleet(fleet_config(show)) as fleet:
        agent, link = make_agent(fleet.api_ports[0], 1, show, LEAD_S[api], api)
        ep = fleet.links[0][0]
        vehicle = fleet.vehicles[0]
        seen: dict[str, Any] = {}

        async def cut_mid_show() -> None:
            await _until(lambda: agent.life.phase is Phase.SHOW and (agent.show_time() or 0) > 1)
            await _until(lambda: str(vehicle.mode.value) == "guided")
            cut(ep)
            t_cut = time.monotonic()
            await _until(lambda: not agent.fc.link_ok(), 3.0)
            seen["detect_s"] = time.monotonic() - t_cut
            n0 = agent.stats.setpoints
            await asyncio.sleep(max(0.0, CUT_S - (time.monotonic() - t_cut)))
            seen["during"] = agent.stats.setpoints - n0
            seen["failsafe"] = agent.failsafe
            seen["status"] = agent.status()
            seen["vehicle_mode"] = str(vehicle.mode.value)  # the autopilot's own failsafe
            restore(ep)
            t_back = time.monotonic()
            await _until(lambda: agent.fc.handshakes == 2, 5.0)
            await _until(lambda: str(vehicle.mode.value) == "guided", 5.0)
            seen["back_s"] = time.monotonic() - t_back

        async with asyncio.timeout(slow(35)), asyncio.TaskGroup() as tg:
            tg.create_task(cut_mid_show())
            r = tg.create_task(agent.run())
        assert r.result() == 0, agent.stats.failsafes
        assert seen["detect_s"] < 2.5
        assert seen["during"] == 0  # stopped commanding while the link was down
        assert seen["failsafe"] == "flight-controller link lost"
        assert seen["status"].fc_link is False
        assert seen["status"].failsafe == "flight-controller link lost"
        assert any(not s.fc_link for s in link.states)  # reported to the ground
        assert seen["vehicle_mode"] in ("hold", "brake")  # setpoints timed out on board
        assert seen["back_s"] < 3.0  # re-handshaked and back in offboard
        assert agent.stats.failsafes == ["flight-controller link lost"]
        phases = [str(t.new) for t in agent.life.history]
        assert phases[-3:] == ["show", "landing", "landed"], phases
        err = np.asarray(agent.stats.track_err)
        assert np.all(np.isfinite(err))
        assert float(err[-20:].mean()) < 0.5
        assert not vehicle.armed
    said = [r.getMessage() for r in caplog.records if "flight-controller link" in r.getMessage()]
    # the first link is no recovery ("link back (handshake 0)" at start-up said it was)
    assert said[0] == "flight-controller link up", said
    assert [m for m in said if m.startswith("flight-controller link back")], said
    assert not any("handshake 0" in m for m in said), said


async def test_sitl_clock_offset_refuses_the_start() -> None:
    show = short_show(5.0)
    base = fleet_config(show)
    cfg = FleetConfig(**{**base.__dict__, "unix_epoch": time.time() - 0.5})
    async with SimFleet(cfg) as fleet:
        agent, link = make_agent(fleet.api_ports[0], 1, show, 3.0, max_clock_offset_s=0.05)
        async with asyncio.timeout(slow(15)), asyncio.TaskGroup() as tg:
            r = tg.create_task(agent.run())
            await _until(lambda: any(t.event is Event.PREFLIGHT_FAILED for t in agent.life.history))
            off = agent.clock_offset()
        assert r.result() == 1  # standalone: a refused start ends the run, with the reason
        assert agent.failsafe.startswith("start refused: pre-flight failed: clock not synced")
        assert off is not None
        assert 0.4 < off < 0.7, off
        assert agent.life.phase is Phase.LOADED
        assert not fleet.vehicles[0].armed
        assert link.acks[-1][:2] == ("start", False)
        assert "clock not synced: offset" in link.acks[-1][2]


async def test_a_dropped_tcp_link_is_dialled_again() -> None:
    """An autopilot (or a telemetry router) that closes the TCP link: the link goes down
    and is dialled again; the agent's autopilot task must not end on it."""
    from companion.autopilot import parse_fc_url
    from companion.pymavlink_fc import PymavlinkAutopilot
    from shared.mavlink_dialect import mav

    vehicle = mav.MAVLink(None, srcSystem=7, srcComponent=1)
    hb = mav.MAVLink_heartbeat_message(2, 12, 129, 0, 4, 3).pack(vehicle)
    accepted: list[int] = []
    stop = asyncio.Event()

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        accepted.append(len(accepted) + 1)
        with contextlib.suppress(ConnectionError):
            writer.write(hb)
            await writer.drain()
            while len(accepted) > 1 and not stop.is_set():  # the first link is dropped at once
                await asyncio.sleep(0.1)
                writer.write(hb)
                await writer.drain()
        writer.close()
        with contextlib.suppress(ConnectionError):
            await writer.wait_closed()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    fc = PymavlinkAutopilot(parse_fc_url(f"tcp://127.0.0.1:{port}"), 7)
    async with server, fc:
        task = asyncio.create_task(fc.run())
        await _until(lambda: len(accepted) >= 2 and fc.telemetry.heartbeat_time > 0, 8.0)
        assert not task.done()  # still running: the drop ended nothing
        before = fc.telemetry.heartbeat_time
        await _until(lambda: fc.telemetry.heartbeat_time > before, 3.0)  # and reading again
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        stop.set()
        await asyncio.sleep(0.3)  # the handler closes its side
