"""The dashboard in headless Chromium against a real GCS fed by simulated agents over MQTT."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.support.agents import SimAgent, running_agents
from tests.support.dashboard import OUT, live_gcs, open_dashboard, pixel, stats, wait_stats
from tests.support.gcs import TOKEN
from tests.support.shows import DEFAULT_HOMES, DEFAULT_SHOW, colliding_default
from tests.support.timing import slow

if TYPE_CHECKING:  # Playwright may be absent: the browser fixture then skips
    from playwright.async_api import Browser

pytestmark = [pytest.mark.browser, pytest.mark.network, pytest.mark.broker, pytest.mark.timeout(60)]

IDLE_RGB = [120, 144, 176]


async def test_live_fleet_colours_table_upload_and_hold(browser: Browser, tmp_path: Path) -> None:
    agents = [SimAgent(10 + i, (x, y, 0.0)) for i, (x, y) in enumerate(DEFAULT_HOMES)]
    async with live_gcs(tmp_path) as gcs, running_agents(agents, gcs.mqtt_port):
        page = await open_dashboard(browser, gcs)
        # the page loads clean and the fleet arrives over the telemetry socket
        s = await wait_stats(page, "s.fleet === 10 && s.drawn === 10 && s.tableRows === 10")
        assert gcs.errors() == []
        assert s["socket"] == "live"
        assert sorted(p["sysid"] for p in s["points"]) == [a.sysid for a in agents]
        # look straight down so no drone hides another, then read the drawn pixels
        await page.evaluate("() => { const c = window.skyformDashboard.camera; c.el = 1.5; }")
        s = await wait_stats(page, "s.rafFrames > 0")
        await page.wait_for_timeout(100)
        s = await stats(page)
        for p in s["points"]:
            assert p["rgb"] == IDLE_RGB
            assert await pixel(page, "view3d", p["x"], p["y"]) == IDLE_RGB
        renders = s["tableRenders"]
        await wait_stats(page, f"s.tableRenders > {renders + 3}")
        assert await page.locator("#fleet .ft-scroll .ft-row:not([hidden])").count() == 10

        # upload a good show (through the page), load it: drones take the show's LED colours
        await page.set_input_files("#file", str(DEFAULT_SHOW))
        s = await wait_stats(page, "s.selected !== null && s.mode === 'preview'")
        show_id = s["selected"]
        r = await gcs.http.post(f"/shows/{show_id}/load", json={})
        assert r.json()["delivery"]["complete"], r.text
        await page.evaluate("() => window.skyformDashboard.setMode('live')")
        await page.evaluate("() => window.skyformDashboard.refresh()")
        s = await wait_stats(page, f"s.loaded === '{show_id}' && s.ghosts === 10 && s.drawn === 10")
        await page.evaluate("() => { const c = window.skyformDashboard.camera; c.el = 1.5; }")
        preview = (await gcs.http.get(f"/shows/{show_id}/preview", params={"frames": 2})).json()
        slot_of = {
            int(v): int(k)
            for k, v in (await gcs.http.get("/dashboard/plan")).json()["assignment"].items()
        }
        await page.wait_for_timeout(100)
        s = await stats(page)
        for p in s["points"]:
            want = preview["colors"][0][slot_of[p["sysid"]] - 1]
            assert p["rgb"] == want
            assert await pixel(page, "view3d", p["x"], p["y"]) == want
        OUT.mkdir(parents=True, exist_ok=True)
        await page.screenshot(path=str(OUT / "live-10.png"))
        assert gcs.errors() == []

        # a bad show: rejected, its findings listed with the drones and time they name
        bad = tmp_path / "bad-show.json"
        bad.write_bytes(colliding_default())
        await page.set_input_files("#file", str(bad))
        finding = page.locator("#findings .finding.error").first
        await finding.wait_for(timeout=slow(10_000))
        text = await finding.inner_text()
        assert "separation" in text, text
        assert "drones 1, 2" in text, text
        assert "0:27.9" in text, text
        assert "rejected" in await page.locator("#findings-title").inner_text()
        # the only console errors: the browser's note of the expected 422
        assert all("422" in e for e in gcs.errors()), gcs.errors()

        # hold, confirmed in the dialog, reaches every agent
        await page.click("[data-command=hold]")
        await page.locator("#confirm[open]").wait_for()
        assert "HOLD" in await page.locator("#confirm-text").inner_text()
        await page.click("#confirm-ok")
        acked = page.locator("#log li.log-ok", has_text="hold: 10 acked")
        await acked.wait_for(timeout=slow(10_000))
        assert all("Hold" in a.kinds() for a in agents)
        await wait_stats(page, "s.fleet === 10")
        await page.wait_for_function(
            "() => [...document.querySelectorAll('#fleet .ft-row:not([hidden])')]"
            ".filter(r => r.textContent.includes('hold')).length === 10",
            timeout=slow(10_000),
        )


async def test_preview_scrub_and_cancelled_command(browser: Browser, tmp_path: Path) -> None:
    agent = SimAgent(7, (0.0, 0.0, 0.0))
    async with live_gcs(tmp_path) as gcs, running_agents([agent], gcs.mqtt_port):
        r = await gcs.http.post("/shows?filename=default.json", content=DEFAULT_SHOW.read_bytes())
        assert r.status_code == 201, r.text
        page = await open_dashboard(browser, gcs)
        await wait_stats(page, "s.fleet === 1")
        await page.select_option("#shows", r.json()["id"])
        s = await wait_stats(page, "s.mode === 'preview' && s.drones === 10 && s.drawn === 10")
        before = sorted((p["x"], p["y"]) for p in s["points"])
        await page.locator("#scrub").fill("500")  # mid-show: the formation has moved
        await page.wait_for_timeout(100)
        s = await stats(page)
        assert sorted((p["x"], p["y"]) for p in s["points"]) != before
        dur = (await gcs.http.get(f"/shows/{r.json()['id']}/preview", params={"frames": 2})).json()
        half = dur["t"][-1] / 2
        assert (
            f"preview {int(half // 60)}:{half % 60:04.1f}"
            in await page.locator("#tlabel").inner_text()
        )
        await page.screenshot(path=str(OUT / "preview.png"))
        # a cancelled abort sends nothing
        await page.click("[data-command=abort]")
        await page.click("#confirm-cancel")
        await page.locator("#log li", has_text="abort cancelled").wait_for()
        assert agent.kinds() == []
        assert gcs.errors() == []


async def test_token_in_the_address_is_saved_and_never_in_a_url(
    browser: Browser, tmp_path: Path
) -> None:
    """/?token=T: the token was never saved nor taken out of the address bar, and the
    telemetry socket carried it as ?token= (printed by uvicorn's access log)."""
    async with live_gcs(tmp_path) as gcs:
        page = await open_dashboard(browser, gcs)
        sockets: list[str] = []
        page.on("websocket", lambda ws: sockets.append(ws.url))
        await wait_stats(page, "s.socket === 'live'")
        assert await page.evaluate("() => location.search") == ""
        stored = await page.evaluate("() => localStorage.getItem('skyform.token')")
        assert stored == TOKEN
        # reopened without the token (a bookmark of the cleaned address): still live, from
        # the saved token, and no socket URL ever held it
        await page.goto(f"{gcs.base}/")
        await page.wait_for_function("() => window.skyformDashboard !== undefined")
        await wait_stats(page, "s.socket === 'live'")
        assert sockets
        assert all("token" not in u and TOKEN not in u for u in sockets), sockets
        assert gcs.errors() == []
