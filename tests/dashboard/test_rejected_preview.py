"""A rejected upload's findings jump into a preview of the file the operator dropped: the
GCS stores nothing, so ``POST /api/v1/dashboard/preview`` samples the file itself."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.support.dashboard import live_gcs, open_dashboard, wait_stats
from tests.support.gcs import AUTH
from tests.support.shows import colliding_default
from tests.support.timing import slow

if TYPE_CHECKING:  # Playwright may be absent: the browser fixture then skips
    from playwright.async_api import Browser

pytestmark = [pytest.mark.network, pytest.mark.broker, pytest.mark.timeout(60)]


@pytest.mark.browser
async def test_rejected_findings_jump_to_their_drones_and_time(
    browser: Browser, tmp_path: Path
) -> None:
    """Before, a rejected upload's findings were listed disabled (no preview to jump into)."""
    bad = tmp_path / "bad-show.json"
    bad.write_bytes(colliding_default())
    async with live_gcs(tmp_path) as gcs:
        page = await open_dashboard(browser, gcs)
        await page.set_input_files("#file", str(bad))
        btn = page.locator("#findings .finding.error .finding-btn", has_text="separation").first
        await btn.wait_for(timeout=slow(10_000))
        await page.wait_for_function(
            "() => { const b = document.querySelector('#findings .finding.error .finding-btn');"
            " return b && !b.disabled; }",
            timeout=slow(10_000),
        )
        await btn.click()
        s = await wait_stats(page, "s.mode === 'preview' && s.highlight.length === 2")
        assert s["highlight"] == [1, 2]
        assert s["drones"] == s["drawn"] == 10
        assert s["selected"] is None  # nothing stored: nothing to load or start
        assert "rejected" in await page.locator("#findings-title").inner_text()
        assert (await page.locator("#tlabel").inner_text()).startswith("preview 0:27.9 / 1:59.5")
        # the two drones the finding names are on the same spot at that time
        pts = {p["sysid"]: (p["x"], p["y"]) for p in s["points"]}
        assert abs(pts[1][0] - pts[2][0]) < 2, pts
        assert abs(pts[1][1] - pts[2][1]) < 2, pts
        assert (await gcs.http.get("/shows")).json() == []
        # the only console errors: the browser's note of the upload's expected 422
        assert all("422" in e for e in gcs.errors()), gcs.errors()


async def test_preview_route_of_an_unreadable_file_is_a_422(tmp_path: Path) -> None:
    async with live_gcs(tmp_path) as gcs:
        r = await gcs.http.post("/dashboard/preview?filename=x.json", content=b"{nope")
        assert r.status_code == 422, r.text
        assert r.json()["detail"]["findings"][0]["rule"] == "structure.unreadable"
        r = await gcs.http.post(
            "/dashboard/preview",
            content=colliding_default(),
            headers={"Authorization": "Bearer wrong"},
        )
        assert r.status_code == 401
        r = await gcs.http.post(
            "/dashboard/preview?frames=3", content=colliding_default(), headers=AUTH
        )
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["show_id"] is None
        assert len(body["t"]) == 3
        assert len(body["pos"][0]) == 10
        assert any(f["rule"] == "separation.min_distance" for f in body["findings"])
