"""The dashboard as an operator meets it on show night: which way is north, a GCS that goes
away under the open page, a wrong token, the view after a load, times in two zones."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.support.agents import SimAgent, running_agents
from tests.support.dashboard import OUT, live_gcs, open_dashboard, stats, wait_online, wait_stats
from tests.support.shows import DEFAULT_HOMES, DEFAULT_SHOW
from tests.support.timing import slow

if TYPE_CHECKING:  # Playwright may be absent: the browser fixture then skips
    from playwright.async_api import Browser, Page

pytestmark = [pytest.mark.browser, pytest.mark.network, pytest.mark.broker, pytest.mark.timeout(60)]

RED, GREEN = (255, 0, 0), (0, 255, 0)


async def centroid(page: Page, canvas: str, rgb: tuple[int, int, int]) -> tuple[float, float]:
    """The mean CSS point of the canvas pixels that are exactly ``rgb``."""
    xy: list[float] | None = await page.evaluate(
        """([id, rgb]) => {
            const cv = document.getElementById(id);
            const k = cv.width / cv.clientWidth;
            const d = cv.getContext('2d').getImageData(0, 0, cv.width, cv.height).data;
            let n = 0, sx = 0, sy = 0;
            for (let i = 0; i < d.length; i += 4) {
                if (d[i] === rgb[0] && d[i + 1] === rgb[1] && d[i + 2] === rgb[2]) {
                    const p = i / 4; sx += p % cv.width; sy += Math.floor(p / cv.width); n++;
                }
            }
            return n ? [sx / n / k, sy / n / k] : null;
        }""",
        [canvas, list(rgb)],
    )
    assert xy is not None, f"no {rgb} pixel in #{canvas}"
    return xy[0], xy[1]


async def test_views_put_north_up_and_east_right(browser: Browser, tmp_path: Path) -> None:
    """Positions are (x north, y east, z up), turned by the show's heading: the views drew
    x as east and y as north, so the top view, labelled N ↑, showed the field mirrored
    across its diagonal (a drone 20 m north drawn 20 m east)."""
    north = SimAgent(1, (20.0, 0.0, 0.0), led=RED)
    east = SimAgent(2, (0.0, 20.0, 0.0), led=GREEN)
    async with live_gcs(tmp_path) as gcs, running_agents([north, east], gcs.mqtt_port):
        page = await open_dashboard(browser, gcs)
        await wait_stats(page, "s.fleet === 2 && s.drawn === 2")
        await page.wait_for_timeout(200)
        nx, ny = await centroid(page, "viewtop", RED)
        ex, ey = await centroid(page, "viewtop", GREEN)
        assert ny < ey - 20, ("north is up in the top view", (nx, ny), (ex, ey))
        assert ex > nx + 20, ("east is right in the top view", (nx, ny), (ex, ey))
        # the audience view from the south (az 0): east to the right
        pts = {p["sysid"]: p for p in (await stats(page))["points"]}
        assert pts[2]["x"] > pts[1]["x"] + 20, pts

        # a show whose x axis points east (heading 90°): its slot 1 home (x −2.5, y −3.75)
        # is 2.5 m west and 3.75 m north, slot 9 (2.5, −3.75) east of it, slot 4
        # (−2.5, 3.75) south of it
        d = json.loads(DEFAULT_SHOW.read_text())
        d["origin"]["heading_deg"] = 90.0
        r = await gcs.http.post("/shows?filename=east.json", content=json.dumps(d).encode())
        assert r.status_code == 201, r.text
        await page.evaluate(f"() => window.skyformDashboard.selectShow('{r.json()['id']}')")
        await wait_stats(page, "s.mode === 'preview' && s.drawn === 10")
        await page.evaluate("() => Object.assign(window.skyformDashboard.camera, {az: 0, el: 1.5})")
        await page.wait_for_timeout(200)
        pts = {p["sysid"]: p for p in (await stats(page))["points"]}
        assert pts[9]["x"] > pts[1]["x"] + 5, pts
        assert abs(pts[9]["y"] - pts[1]["y"]) < 5, pts
        assert pts[4]["y"] > pts[1]["y"] + 5, pts
        assert abs(pts[4]["x"] - pts[1]["x"]) < 5, pts
        OUT.mkdir(parents=True, exist_ok=True)
        await page.screenshot(path=str(OUT / "north-up.png"))
        assert gcs.errors() == []


async def test_gcs_gone_the_fleet_goes_silent(browser: Browser, tmp_path: Path) -> None:
    """With the GCS gone, the table kept its last snapshot as it was: every vehicle green,
    'last seen 0.2 s', for as long as the GCS stayed away."""
    agents = [SimAgent(10 + i, (x, y, 0.0)) for i, (x, y) in enumerate(DEFAULT_HOMES[:3])]
    async with live_gcs(tmp_path) as gcs, running_agents(agents, gcs.mqtt_port):
        page = await open_dashboard(browser, gcs)
        s = await wait_stats(page, "s.fleet === 3 && s.socket === 'live'")
        assert s["counts"] == [3, 0, 0], s["counts"]
        gcs.server.should_exit = True
        await wait_stats(page, "s.socket !== 'live'")
        # silent > 3 s is red: every row, in the table and in the summary
        s = await wait_stats(page, "s.counts[2] === 3", timeout_ms=8_000)
        cells = await page.locator("#fleet .ft-scroll .ft-row:not([hidden]) .ft-cell.bad").count()
        assert cells >= 3, cells
        summary = await page.locator("#summary").inner_text()
        assert "3 red" in summary, summary
        assert "no telemetry for" in summary, summary
        await page.screenshot(path=str(OUT / "gcs-gone.png"))


async def test_wrong_or_missing_token_is_named(browser: Browser, tmp_path: Path) -> None:
    """The socket is refused at its handshake (the browser sees code 1006, never 1008), so
    the pill said 'closed: reconnecting' for a wrong token, as if the GCS were down."""
    async with live_gcs(tmp_path) as gcs:
        page = await open_dashboard(browser, gcs, url=f"{gcs.base}/?token=not-the-token")
        pill = page.locator("#conn")
        await page.wait_for_function(
            "() => document.getElementById('conn').textContent === 'closed: token rejected'",
            timeout=slow(10_000),
        )
        assert await pill.get_attribute("data-state") == "bad"
        assert "token rejected" in await page.locator("#plan").inner_text()
        await page.fill("#token", "")
        await page.press("#token", "Enter")
        await page.evaluate("() => window.skyformDashboard.refresh()")
        await page.wait_for_function(
            "() => document.getElementById('conn').textContent === 'closed: token needed'",
            timeout=slow(10_000),
        )
        await page.fill("#token", gcs.page_url().split("token=")[1])
        await page.press("#token", "Enter")
        await wait_stats(page, "s.socket === 'live'")
        await page.evaluate("() => window.skyformDashboard.refresh()")
        assert await pill.inner_text() == "live"
        assert "token" not in await page.locator("#plan").inner_text()


async def test_load_shows_the_live_fleet_and_times_name_utc(
    browser: Browser, tmp_path: Path
) -> None:
    """After an upload the page previews the show; a load (or a start) left it there, so
    the audience view kept showing the preview's frame instead of the fleet. The start's
    confirmation gave the local time with no zone."""
    agents = [SimAgent(10 + i, (x, y, 0.0)) for i, (x, y) in enumerate(DEFAULT_HOMES)]
    async with live_gcs(tmp_path) as gcs, running_agents(agents, gcs.mqtt_port):
        page = await open_dashboard(browser, gcs, timezone_id="America/New_York")
        await wait_stats(page, "s.fleet === 10")
        await page.set_input_files("#file", str(DEFAULT_SHOW))
        s = await wait_stats(page, "s.selected !== null && s.mode === 'preview'")
        await wait_online(gcs, 10)
        await page.click("#load")
        await page.click("#confirm-ok")
        await page.locator("#log li.log-ok", has_text="10 acked").wait_for(timeout=slow(10_000))
        s = await wait_stats(page, f"s.mode === 'live' && s.loaded === '{s['selected']}'")
        assert s["drones"] == 10
        assert (await page.locator("#tlabel").inner_text()).startswith("live")

        # 12:00 on the wall in New York (EST, UTC−5) is 17:00 UTC: the dialog says both
        await page.fill("#start-at", "2030-01-15T12:00:00")
        await page.click("#start")
        text = await page.locator("#confirm-text").inner_text()
        assert "12:00:00" in text, text
        assert "EST" in text, text
        assert "2030-01-15 17:00:00 UTC" in text, text
        await page.click("#confirm-cancel")
        assert not any(type(c).__name__ == "StartAt" for a in agents for c in a.received)
        assert gcs.errors() == []


async def test_narrow_window_keeps_every_drone_in_view(browser: Browser, tmp_path: Path) -> None:
    """The fit framed the show in the vertical field of view only: in a view narrower than
    tall (a half-screen window) drones fell off its sides."""
    agents = [SimAgent(10 + i, (x, y, 0.0)) for i, (x, y) in enumerate(DEFAULT_HOMES)]
    async with live_gcs(tmp_path) as gcs, running_agents(agents, gcs.mqtt_port):
        r = await gcs.http.post("/shows?filename=default.json", content=DEFAULT_SHOW.read_bytes())
        show_id = r.json()["id"]
        await wait_online(gcs, 10)
        r = await gcs.http.post(f"/shows/{show_id}/load", json={})
        assert r.json()["delivery"]["complete"], r.text
        page = await open_dashboard(browser, gcs, width=400)
        await wait_stats(page, f"s.loaded === '{show_id}' && s.drawn === 10")
        await page.wait_for_timeout(200)
        box = await page.locator("#view3d").bounding_box()
        assert box is not None
        assert box["width"] < box["height"], box
        for p in (await stats(page))["points"]:
            assert 0 <= p["x"] <= box["width"], (p, box)
            assert 0 <= p["y"] <= box["height"], (p, box)
        await page.screenshot(path=str(OUT / "narrow.png"))
        assert gcs.errors() == []


async def test_the_live_clock_stops_at_the_show_end(browser: Browser, tmp_path: Path) -> None:
    """After the planned end the label counted on ('live 4:01 / 1:59.5'): it now stops at
    the show's duration and says the show is over."""
    import time

    agents = [SimAgent(10 + i, (x, y, 0.0)) for i, (x, y) in enumerate(DEFAULT_HOMES)]
    async with live_gcs(tmp_path) as gcs, running_agents(agents, gcs.mqtt_port):
        r = await gcs.http.post("/shows?filename=default.json", content=DEFAULT_SHOW.read_bytes())
        show_id = r.json()["id"]
        await wait_online(gcs, 10)
        assert (await gcs.http.post(f"/shows/{show_id}/load", json={})).status_code == 200
        # a start that stood 1000 s ago (a show of 119.5 s: long over)
        await asyncio.to_thread(gcs.app.state.gcs.store.set_start, time.time() - 1000.0)
        page = await open_dashboard(browser, gcs)
        label = page.locator("#tlabel")
        await page.wait_for_function(
            "() => document.querySelector('#tlabel').textContent.includes('show over')",
            timeout=slow(10_000),
        )
        assert await label.inner_text() == "live (show over) 1:59.5 / 1:59.5"
        assert gcs.errors() == []
