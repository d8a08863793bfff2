"""Speed: 1000 vehicles at 5 Hz telemetry, frame rate measured in headless Chromium.

The GCS registry is fed in-process (1000 MQTT clients would measure the broker, not the
page); the page gets the real telemetry socket at 5 Hz. Frame timing is requestAnimationFrame
intervals over 3 s. Run with ``-s`` to see the number; it is also written to out/dashboard/.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from pathlib import Path

import pytest
from playwright.async_api import Browser

from gcs.fleet import FleetRegistry
from shared.fleet_protocol import Telemetry
from tests.dashboard.conftest import OUT, live_gcs, open_dashboard, wait_stats

pytestmark = [pytest.mark.browser, pytest.mark.network, pytest.mark.timeout(60)]

N = 1000
HZ = 5.0
MIN_FPS = 30.0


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


async def test_fps_with_1000_drones_at_5hz(browser: Browser, tmp_path: Path) -> None:
    async with live_gcs(tmp_path, telemetry_hz=HZ) as gcs:
        stop = asyncio.Event()
        feeder = asyncio.create_task(feed(gcs.app.state.gcs.registry, stop))
        try:
            page = await open_dashboard(browser, gcs)
            s = await wait_stats(page, f"s.fleet === {N} && s.drawn === {N}", 15_000)
            frames0 = s["telemetryFrames"]
            fps = await page.evaluate("() => window.skyformDashboard.measureFps(3000)")
            s = await wait_stats(page, "true")
            OUT.mkdir(parents=True, exist_ok=True)
            await page.screenshot(path=str(OUT / "fleet-1000.png"))
        finally:
            stop.set()
            await feeder
        result = {
            "drones": N,
            "telemetry_hz": HZ,
            "socket_frames_in_3s": s["telemetryFrames"] - frames0,
            **fps,
        }
        (OUT / "fps.json").write_text(json.dumps(result, indent=1))
        print(f"\ndashboard fps: {json.dumps(result)}")
        assert s["tableRows"] == N
        assert s["visibleRows"] < 100  # virtualised
        assert s["counts"][2] > 0  # the red rows are flagged
        assert gcs.errors() == []
        assert result["socket_frames_in_3s"] >= 10
        assert fps["fps"] >= MIN_FPS, result
