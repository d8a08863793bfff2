"""The dashboard draws each drone in its live LED colour (the fleet's ``led``) when the
agent reports one, and in the show's planned colour when it does not."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.support.agents import SimAgent, running_agents
from tests.support.dashboard import (
    live_gcs,
    open_dashboard,
    pixel,
    stats,
    upload_and_load,
    wait_stats,
)
from tests.support.shows import DEFAULT_HOMES, DEFAULT_SHOW

if TYPE_CHECKING:  # Playwright may be absent: the browser fixture then skips
    from playwright.async_api import Browser

pytestmark = [pytest.mark.browser, pytest.mark.network, pytest.mark.broker, pytest.mark.timeout(60)]

LIVE = (0, 255, 64)  # not a colour the default show plans at its start
OFF = [64, 68, 78]  # an unlit LED (reported 0, 0, 0), drawn dim (main.js OFF_RGB)


async def test_live_led_colour_wins_over_the_plan(browser: Browser, tmp_path: Path) -> None:
    agents = [SimAgent(10 + i, (x, y, 0.0)) for i, (x, y) in enumerate(DEFAULT_HOMES)]
    agents[0].led = LIVE
    agents[1].led = (0, 0, 0)
    async with live_gcs(tmp_path) as gcs, running_agents(agents, gcs.mqtt_port):
        show_id, _ = await upload_and_load(gcs, DEFAULT_SHOW, 10)
        fleet = (await gcs.http.get("/fleet")).json()
        assert {v["sysid"]: v["led"] for v in fleet}[10] == list(LIVE)
        page = await open_dashboard(browser, gcs)
        await wait_stats(page, f"s.loaded === '{show_id}' && s.ghosts === 10 && s.drawn === 10")
        await page.evaluate("() => { const c = window.skyformDashboard.camera; c.el = 1.5; }")
        preview = (await gcs.http.get(f"/shows/{show_id}/preview", params={"frames": 2})).json()
        plan = (await gcs.http.get("/dashboard/plan")).json()["assignment"]
        slot_of = {int(v): int(k) for k, v in plan.items()}
        await page.wait_for_timeout(100)
        s = await stats(page)
        by_sysid = {p["sysid"]: p for p in s["points"]}
        planned = preview["colors"][0][slot_of[10] - 1]
        assert planned != list(LIVE)
        for sysid, p in by_sysid.items():
            want = {10: list(LIVE), 11: OFF}.get(sysid, preview["colors"][0][slot_of[sysid] - 1])
            assert p["rgb"] == want, sysid
            assert await pixel(page, "view3d", p["x"], p["y"]) == want, sysid
        # the colour changes live: the page follows
        agents[0].led = (255, 0, 255)
        await wait_stats(page, "s.points.some(p => p.sysid === 10 && p.rgb.join() === '255,0,255')")
        assert gcs.errors() == []
