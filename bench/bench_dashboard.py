"""Dashboard frame rate: 1000 drones at 5 Hz telemetry in headless Chromium (target ≥ 30 fps).

    .venv/bin/python bench/bench_dashboard.py [--runs 3] [--seconds 3]

Runs the measurement of ``tests/dashboard/test_fps.py`` (a real uvicorn GCS with its own
broker, its fleet registry fed in-process at 5 Hz, the page on the real telemetry socket;
requestAnimationFrame intervals over ``--seconds``) ``--runs`` times, each in a fresh
GCS and page, and prints per run: fps, p95 and max frame interval, telemetry frames the
page got, and the page's own JavaScript cost per frame by part (frame build, 3D view, top
view, table). Then the median fps and its ratio to the 30 fps target. The JavaScript cost
is a few ms of a frame: the rest is Chromium's software raster and compositor (no GPU
here) and the GCS and feeder sharing the 2 cores, which is why the figure moves a lot.
Needs Debian's ``/usr/bin/chromium`` and Playwright for Python.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_FPS = 30.0
CHROMIUM = Path("/usr/bin/chromium")


async def main(runs: int, seconds: float) -> int:
    from playwright.async_api import async_playwright

    from tests.dashboard.conftest import CHROMIUM_ARGS
    from tests.dashboard.test_fps import HZ, N, measure

    print(f"{N} drones, telemetry {HZ:g} Hz, {seconds:g} s per run, {os.cpu_count()} CPUs")
    fps: list[float] = []
    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            for k in range(runs):
                with tempfile.TemporaryDirectory() as tmp:
                    r, _, errors = await measure(browser, Path(tmp), ms=int(seconds * 1000))
                cost = ", ".join(f"{p} {v:.2f}" for p, v in r["cost_ms"].items())
                print(
                    f"run {k + 1}: {r['fps']:.1f} fps, p95 {r['p95_ms']:.1f} ms, max "
                    f"{r['max_ms']:.1f} ms, {r['socket_frames']} telemetry frames; JS ms/frame: "
                    f"{cost}{'; console errors: ' + str(errors) if errors else ''}"
                )
                fps.append(float(r["fps"]))
        finally:
            await browser.close()
    med = statistics.median(fps)
    verdict = "met" if med >= TARGET_FPS else "MISSED"
    print(
        f"median {med:.1f} fps (min {min(fps):.1f}, max {max(fps):.1f}) = "
        f"{med / TARGET_FPS:.2f}x the {TARGET_FPS:g} fps target: {verdict}"
    )
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0)
    a = ap.parse_args()
    if not CHROMIUM.exists():
        sys.exit(
            f"bench_dashboard: error: {CHROMIUM} absent (apt-get install chromium chromium-driver)"
        )
    if a.runs < 1 or not 0.5 <= a.seconds <= 60:
        sys.exit("bench_dashboard: error: --runs ≥ 1 and --seconds in 0.5..60")
    sys.exit(asyncio.run(main(a.runs, a.seconds)))
