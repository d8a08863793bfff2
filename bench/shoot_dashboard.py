"""Screenshot the dashboard during a full-stack rehearsal (``skyform rehearse SHOW --wire``).

The wire rehearsal runs its GCS in-process (REST through the ASGI app, no HTTP port), so
this script runs the same rehearsal (``sim.fullstack.run_wire``) and serves that very GCS app
over HTTP as well (uvicorn on 127.0.0.1, lifespan left to the rehearsal), waits until the
show has flown ``--at`` seconds, opens the dashboard in headless Chromium (Debian's
``/usr/bin/chromium`` via Playwright) and saves a screenshot; the rehearsal then lands
and ends as usual. Drones are drawn in the LED colours the agents report.

    .venv/bin/python bench/shoot_dashboard.py [SHOW] [--at 40] [--out PNG]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from playwright.async_api import async_playwright

import sim.fullstack.gcs_host as gcs_host
from gcs.broker import free_port
from shared.show import Show
from shared.show.files import load_show
from sim.fullstack.config import WireConfig
from sim.fullstack.orchestrator import run_wire

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-sync"]


class ServedGcs:
    """Wraps ``create_app`` in the wire GCS host: every app it makes is also served on ``port``."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.token: str | None = None
        self.server: uvicorn.Server | None = None
        self._task: asyncio.Task[None] | None = None
        self._create = vars(gcs_host)["create_app"]  # the name GcsHost.start calls

    def install(self) -> None:
        def create_and_serve(settings: Any) -> Any:
            app = self._create(settings)
            self.token = settings.token
            if self.server is None:
                cfg = uvicorn.Config(
                    app, host="127.0.0.1", port=self.port, lifespan="off", log_level="warning"
                )
                self.server = uvicorn.Server(cfg)
                self._task = asyncio.get_running_loop().create_task(self.server.serve())
            return app

        vars(gcs_host)["create_app"] = create_and_serve

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/?token={self.token}"

    async def close(self) -> None:
        if self.server is not None and self._task is not None:
            self.server.should_exit = True
            await asyncio.wait_for(self._task, 10)


async def shoot(gcs: ServedGcs, at_s: float, out: Path, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while gcs.server is None or not gcs.server.started:
        if time.monotonic() > deadline:
            raise TimeoutError("the rehearsal's GCS never started")
        await asyncio.sleep(0.2)
    print(f"dashboard: {gcs.url}", flush=True)
    api = f"http://127.0.0.1:{gcs.port}/api/v1"
    async with httpx.AsyncClient(headers={"Authorization": f"Bearer {gcs.token}"}) as c:
        while True:  # until the show has run at_s seconds
            if time.monotonic() > deadline:
                raise TimeoutError("the show did not reach the screenshot time")
            plan = (await c.get(f"{api}/dashboard/plan")).json()
            start = plan.get("start_at")
            if start is not None and time.time() - start >= at_s:
                break
            await asyncio.sleep(0.5)
        fleet = (await c.get(f"{api}/fleet")).json()
    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = await browser.new_page(viewport={"width": 1600, "height": 1000})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            await page.goto(gcs.url)
            await page.wait_for_function(
                "() => { const d = window.skyformDashboard; if (!d) return false;"
                " const s = d.stats(); return s.loaded && s.drawn > 0 && s.ghosts > 0; }",
                timeout=20_000,
            )
            await page.wait_for_timeout(1500)  # a few telemetry frames, the table filled
            stats = await page.evaluate("() => window.skyformDashboard.stats()")
            out.parent.mkdir(parents=True, exist_ok=True)
            await page.screenshot(path=str(out))
        finally:
            await browser.close()
    return {
        "url": gcs.url.split("?")[0],
        "show_time_s": round(time.time() - start, 1),
        "drawn": stats["drawn"],
        "colours": sorted({tuple(p["rgb"]) for p in stats["points"]}),
        "fleet_led": {v["sysid"]: v["led"] for v in fleet},
        "fleet_state": sorted({v["state"] for v in fleet}),
        "page_errors": errors,
        "screenshot": str(out),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("show", nargs="?", default=str(ROOT / "shows" / "default.json"))
    p.add_argument("--at", type=float, default=40.0, help="show time of the screenshot [s]")
    p.add_argument("--out", default=str(ROOT / "docs" / "dashboard-rehearsal.png"))
    p.add_argument("--port", type=int, default=0, help="HTTP port for the GCS (0: any free)")
    a = p.parse_args(argv)
    text = Path(a.show).read_bytes()
    show = load_show(Path(a.show))
    return asyncio.run(rehearse_and_shoot(show, text, a.at, Path(a.out), a.port or free_port()))


async def rehearse_and_shoot(show: Show, text: bytes, at_s: float, out: Path, port: int) -> int:
    gcs = ServedGcs(port)
    gcs.install()
    cfg = WireConfig(compare_fast=False, progress=lambda m: print(f"  wire: {m}", flush=True))
    wire = asyncio.create_task(run_wire(show, text, cfg))
    try:
        shot = await shoot(gcs, at_s, out, timeout_s=at_s + 120.0)
        print(json.dumps(shot, indent=1), flush=True)
        report = (await wire).to_json()
    finally:
        if not wire.done():
            wire.cancel()
        await gcs.close()
    landed = report.get("landed", {})
    print(f"rehearsal: landed {landed.get('count')} / {show.drones}", flush=True)
    return 0 if not shot["page_errors"] else 1


if __name__ == "__main__":
    sys.exit(main())
