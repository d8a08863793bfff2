"""1000 vehicles at 5 Hz telemetry in headless Chromium: the page keeps up, and how fast.

The GCS registry is fed in-process (1000 MQTT clients would measure the broker, not the
page); the page gets the real telemetry socket at 5 Hz. Frame timing is requestAnimationFrame
intervals over 3 s. The test asserts behaviour (every drone drawn, the table virtualised and
flagging, telemetry frames arriving, no frame stalled for a second); the 30 fps target is
``bench/bench_dashboard.py``'s, which runs this same measurement: on a 2-core VM the figure
moved between 34 and 56 fps from one run to the next. Run with ``-s`` to see the number; it
is also written to out/dashboard/fps.json.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from gcs.fleet import FleetRegistry
from shared.fleet_protocol import Telemetry
from tests.support.dashboard import OUT, live_gcs, open_dashboard, wait_stats

if TYPE_CHECKING:  # Playwright may be absent: the browser fixture then skips
    from playwright.async_api import Browser

pytestmark = [pytest.mark.browser, pytest.mark.network, pytest.mark.timeout(60)]

N = 1000
HZ = 5.0


async def feed(registry: FleetRegistry, stop: asyncio.Event) -> None:
    """1000 vehicles in a 40 x 25 grid, bobbing, at HZ; a few low batteries and bad links."""
    k = 0
    while not stop.is_set():
        now = time.time()
        for i in range(N):
            x, y = (i % 40) * 2.0 - 40.0, (i // 40) * 2.0 - 25.0
            z = 20.0 + math.sin(0.5 * k / HZ + i * 0.1)
            registry.telemetry(
                Telemetry(
                    sysid=i + 1,
                    t=now,
                    state="ready",
                    pos=(x, y, z),
                    battery=0.1 if i % 97 == 0 else 0.25 if i % 31 == 0 else 0.9,
                    clock_offset_ms=(i % 7) - 3.0,
                    link_quality=0.3 if i % 113 == 0 else 0.95,
                    preflight_ok=True,
                )
            )
        k += 1
        await asyncio.sleep(1.0 / HZ)


async def measure(
    browser: Browser, tmp_path: Path, ms: int = 3000, screenshot: Path | None = None
) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """(figures, the page's stats after, console errors) for N drones at HZ over ``ms``."""
    async with live_gcs(tmp_path, telemetry_hz=HZ) as gcs:
        stop = asyncio.Event()
        feeder = asyncio.create_task(feed(gcs.app.state.gcs.registry, stop))
        page = await open_dashboard(browser, gcs)
        try:
            s = await wait_stats(page, f"s.fleet === {N} && s.drawn === {N}", 15_000)
            frames0 = s["telemetryFrames"]
            fps = await page.evaluate(f"() => window.skyformDashboard.measureFps({ms})")
            s = await wait_stats(page, "true")
            if screenshot is not None:
                screenshot.parent.mkdir(parents=True, exist_ok=True)
                await page.screenshot(path=str(screenshot))
        finally:
            await page.close()  # its animation loop would load the next measurement
            stop.set()
            await feeder
        result = {
            "drones": N,
            "telemetry_hz": HZ,
            "socket_frames": s["telemetryFrames"] - frames0,
            "seconds": ms / 1000,
            **fps,
        }
        return result, s, gcs.errors()


async def test_fps_with_1000_drones_at_5hz(browser: Browser, tmp_path: Path) -> None:
    result, s, errors = await measure(browser, tmp_path, screenshot=OUT / "fleet-1000.png")
    (OUT / "fps.json").write_text(json.dumps(result, indent=1))
    print(f"\ndashboard fps: {json.dumps(result)}")
    assert s["tableRows"] == N
    assert s["visibleRows"] < 100  # virtualised
    assert s["counts"][2] > 0  # the red rows are flagged
    assert errors == []
    assert result["socket_frames"] >= 10  # 5 Hz for 3 s, the page reading every one
    # Not frozen: the page kept drawing, never stalled for a second. The 30 fps target
    # is measured by bench/bench_dashboard.py.
    assert result["frames"] >= 15, result
    assert result["max_ms"] < 1000.0, result
