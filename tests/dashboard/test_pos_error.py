"""The fleet table's position error is against the plan at the time the position was
sampled: a report ``age_s`` old compared with the plan at *now* read as telemetry delay ×
speed (0.27-0.32 m for every drone of a wire rehearsal tracking to 2.4 cm rms)."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from shared.fleet_protocol import Telemetry
from shared.show import compile_show, parse_show
from tests.support.agents import SimAgent, running_agents
from tests.support.dashboard import live_gcs, open_dashboard, upload_and_load, wait_stats
from tests.support.shows import DEFAULT_HOMES, DEFAULT_SHOW
from tests.support.timing import slow

if TYPE_CHECKING:  # Playwright may be absent: the browser fixture then skips
    from playwright.async_api import Browser

pytestmark = [pytest.mark.browser, pytest.mark.network, pytest.mark.broker, pytest.mark.timeout(60)]

SHOW_T = 5.0  # [s] show time of the report: every drone of the default show moves ≥ 1.6 m/s
AGE = 1.5  # [s] how old the report is when the table is read


@pytest.mark.parametrize("lag", [0.0, 0.8])
async def test_position_error_of_an_old_report_on_plan_is_zero(
    browser: Browser, tmp_path: Path, lag: float
) -> None:
    """``lag``: the report reaches the GCS that long after the agent sampled it (a slow
    link): compared with the plan at its receipt it read lag × speed (1.3 m here)."""
    agents = [SimAgent(10 + i, (x, y, 0.0)) for i, (x, y) in enumerate(DEFAULT_HOMES)]
    cs = compile_show(parse_show(DEFAULT_SHOW.read_text()))
    async with live_gcs(tmp_path) as gcs, running_agents(agents, gcs.mqtt_port):
        show_id, load = await upload_and_load(gcs, DEFAULT_SHOW, 10)
        slot = {v: int(k) for k, v in load["assignment"].items()}[10]
        # vehicle 10 goes quiet (its own reports would overwrite the one fed below)
        agents[0].stopping = True
        await asyncio.sleep(0.5)
        svc = gcs.app.state.gcs
        now = time.time()
        start_at = now - SHOW_T
        await asyncio.to_thread(svc.store.set_start, start_at)
        # one report exactly on the plan at its own (sample) time, then nothing
        x, y, z = (float(c) for c in cs.sample(np.array([SHOW_T - lag])).pos[0, slot - 1])
        svc.registry.telemetry(
            Telemetry(
                sysid=10, t=now - lag, state="show", show_id=show_id, slot=slot, pos=(x, y, z)
            )
        )
        page = await open_dashboard(browser, gcs)
        await wait_stats(page, f"s.loaded === '{show_id}' && s.fleet === 10")
        await page.wait_for_function(
            "() => window.skyformDashboard.rows()"
            f".some(r => r.sysid === 10 && r.age > {AGE} && r.posErr !== null)",
            timeout=slow(10_000),
        )
        rows = await page.evaluate("() => window.skyformDashboard.rows()")
        row = next(r for r in rows if r["sysid"] == 10)
        assert svc.registry.get(10).pos == (x, y, z)  # still the report fed above
        # the plan moved on meanwhile: against the plan at now this read as metres
        later = cs.sample(np.array([SHOW_T + row["age"]])).pos[0, slot - 1]
        assert np.linalg.norm(later - (x, y, z)) > 2.0
        # against the plan at the report's time: ~0 (the page interpolates 200 samples)
        assert row["posErr"] < 0.1, row
        assert gcs.errors() == []
