"""The dashboard against the real stack: a uvicorn GCS (its own broker), ``skyform sim`` with
three vehicles and three ``skyform agent --mqtt`` processes, flying the first three drones
of the wire tests' 16 s show (``tests/wire/short-5.json``).

The page loads clean, the table follows the three vehicles through the show, a hold
confirmed on the page reaches the fleet (every vehicle reports ``hold``), and a screenshot
taken in flight is saved to ``out/dashboard/real-stack.png`` (ignored by git).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from sim.sitl import Flavour
from tests.support.dashboard import OUT, live_gcs, open_dashboard, wait_stats
from tests.support.ports import free_udp_ports
from tests.support.shows import ring_of
from tests.support.sitl_client import FAST_PARAMS
from tests.support.timing import slow

if TYPE_CHECKING:  # Playwright may be absent: the browser fixture then skips
    from playwright.async_api import Browser

# Heavy and real-time like the wire rehearsals: in their xdist group, so two flights do
# not share the cores.
pytestmark = [
    pytest.mark.browser,
    pytest.mark.network,
    pytest.mark.broker,
    pytest.mark.slow,
    pytest.mark.timeout(120),
    pytest.mark.xdist_group("wire"),
]

N = 3
ENV = dict(os.environ)


async def _stop(p: asyncio.subprocess.Process, grace_s: float) -> None:
    """SIGTERM (an agent in the air lands first), then SIGKILL after ``grace_s``."""
    if p.returncode is None:
        p.terminate()
        try:
            await asyncio.wait_for(p.wait(), slow(grace_s))
        except TimeoutError:
            p.kill()
            await p.wait()


@contextlib.asynccontextmanager
async def flying_stack(tmp_path: Path, mqtt_port: int, show: Path) -> AsyncIterator[None]:
    """``skyform sim -n 3 --show`` and one ``skyform agent --mqtt`` per vehicle (slot i
    flies sysid i: the peer table says so and the test loads with that assignment)."""
    base = free_udp_ports(1)[0]
    base = min(base, 65000)
    params = [a for k, v in FAST_PARAMS[Flavour.PX4].items() for a in ("--param", f"{k}={v}")]
    sim = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "skyform.cli", "sim", "--ideal", "-n", str(N), "--autopilot", "px4",
        "--base-port", str(base), "--gcs-base-port", str(base + 10), "--show", str(show),
        *params, "--duration", "110",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=ENV,
    )  # fmt: skip
    agents: list[asyncio.subprocess.Process] = []
    try:
        assert sim.stdout is not None
        line = await asyncio.wait_for(sim.stdout.readline(), slow(20))
        assert f"{N} px4 vehicle(s)".encode() in line, line
        ports = free_udp_ports(N)
        peers = tmp_path / "peers.json"
        rows = [
            {"slot": i + 1, "sysid": i + 1, "host": "127.0.0.1", "port": p}
            for i, p in enumerate(ports)
        ]
        peers.write_text(json.dumps({"peers": rows}))
        for i in range(N):
            agents.append(
                await asyncio.create_subprocess_exec(
                    sys.executable,
                    "-m",
                    "skyform.cli",
                    "agent",
                    "--sysid",
                    str(i + 1),
                    "--fc",
                    f"udpout://127.0.0.1:{base + i}",
                    "--mqtt",
                    f"mqtt://127.0.0.1:{mqtt_port}",
                    "--insecure-fleet-link",  # the in-process GCS here runs no --fleet
                    "--bind",
                    f"127.0.0.1:{ports[i]}",
                    "--peers",
                    str(peers),
                    "--log-dir",
                    str(tmp_path / "logs"),
                    # The SITL's PX4 sinks at 1.5 m/s (MPC_Z_VEL_MAX_DN), short-5 at 1.9: as
                    # an operator would, let the agent raise its limits for the show.
                    "--set-limits",
                    # skyform sim's vehicles fly a first-order velocity loop, which the
                    # ideal-loop gains are tuned for (the designed ones suit a real autopilot)
                    "--gains",
                    "ideal",
                    stdout=asyncio.subprocess.DEVNULL,
                    stderr=asyncio.subprocess.DEVNULL,
                    env=ENV,
                )
            )
        yield
    finally:
        await asyncio.gather(*(_stop(a, 20.0) for a in agents))
        await _stop(sim, 10.0)


async def _fleet_until(gcs: Any, ok: str, cond: Any, timeout_s: float) -> list[dict[str, Any]]:
    """GET /fleet until ``cond(fleet)`` holds (``ok`` names the wait in the failure)."""
    fleet: list[dict[str, Any]] = []
    try:
        async with asyncio.timeout(slow(timeout_s)):
            while not cond(fleet := (await gcs.http.get("/fleet")).json()):  # noqa: ASYNC110
                await asyncio.sleep(0.25)
    except TimeoutError:
        raise AssertionError(f"{ok}: {fleet}") from None
    return fleet


async def test_dashboard_on_a_flying_sitl_fleet(browser: Browser, tmp_path: Path) -> None:
    show = tmp_path / "three.json"
    show.write_text(ring_of(N))
    async with live_gcs(tmp_path) as gcs, flying_stack(tmp_path, gcs.mqtt_port, show):
        page = await open_dashboard(browser, gcs)
        # before a load the vehicles report no position (pos is in a loaded show's frame)
        await wait_stats(page, f"s.fleet === {N} && s.tableRows === {N}", 30_000)
        s = await wait_stats(page, "s.socket === 'live'")
        assert sorted(
            r["sysid"] for r in await page.evaluate("() => window.skyformDashboard.rows()")
        ) == [1, 2, 3]
        # upload through the page; load and start as the wire rehearsal does
        await page.set_input_files("#file", str(show))
        s = await wait_stats(page, "s.selected !== null")
        show_id = s["selected"]
        await _fleet_until(gcs, "online", lambda f: sum(v["online"] for v in f) == N, 30)
        r = await gcs.http.post(
            f"/shows/{show_id}/load", json={"assignment": {"1": 1, "2": 2, "3": 3}}
        )
        assert r.status_code == 200, r.text
        assert r.json()["delivery"]["complete"], r.text
        await _fleet_until(
            gcs,
            "ready",
            lambda f: sum(
                v["show_id"] == show_id and v["clock_offset_ms"] is not None and v["online"]
                for v in f
            ) == N,
            30,
        )  # fmt: skip
        r = await gcs.http.post(f"/shows/{show_id}/start", json={"in_s": 8})
        assert r.status_code == 200, r.text
        assert r.json()["delivery"]["complete"], r.text
        await page.evaluate("() => window.skyformDashboard.setMode('live')")
        # the table follows the vehicles into the show
        await page.wait_for_function(
            f"() => window.skyformDashboard.rows().filter(r => r.state === 'show').length === {N}",
            timeout=slow(30_000),
        )
        renders = (await wait_stats(page, f"s.loaded === '{show_id}'"))["tableRenders"]
        await wait_stats(
            page, f"s.tableRenders > {renders + 3} && s.drawn === {N} && s.ghosts === {N}"
        )
        rows = await page.evaluate("() => window.skyformDashboard.rows()")
        assert all(r["age"] < 3 and r["posErr"] is not None for r in rows), rows
        OUT.mkdir(parents=True, exist_ok=True)
        await page.screenshot(path=str(OUT / "real-stack.png"))
        # a healthy flight tracks to centimetres: no row crosses the 1 m amber threshold
        assert max(r["posErr"] for r in rows) < 1.0, rows
        # hold from the page reaches the fleet, and the vehicles report it
        await page.click("[data-command=hold]")
        await page.locator("#confirm[open]").wait_for()
        await page.click("#confirm-ok")
        acked = page.locator("#log li.log-ok", has_text=f"hold: {N} acked")
        await acked.wait_for(timeout=slow(10_000))
        await _fleet_until(gcs, "hold", lambda f: [v["state"] for v in f] == ["hold"] * N, 10)
        await page.wait_for_function(
            f"() => window.skyformDashboard.rows().filter(r => r.state === 'hold').length === {N}",
            timeout=slow(10_000),
        )
        assert gcs.errors() == []
