"""The agent's estimator against the SITL's sensor model (``skyform sim --sensor``,
``skyform agent --sensor``): the SITL reports LOCAL_POSITION_NED through the fast
rehearsal's sensor model, stamped with its sample time; the agent fuses each sample at
that time and steps its law every tick on the estimate carried to the loop time."""

from __future__ import annotations

import asyncio
import csv
from pathlib import Path

import numpy as np
import pytest

from shared.errors import ConfigError
from sim.sitl import Flavour, SimFleet
from sim.sitl.fleet import check_telemetry_sensor
from tests.companion.helpers import fleet_config, make_agent
from tests.support.shows import short_show
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(45)]


async def test_the_sitl_reports_its_position_through_the_sensor_with_its_sample_time() -> None:
    show = short_show(5.0, drones=2)
    fleet = SimFleet(fleet_config(show, Flavour.PX4, sensor="rtk"))
    errs, lags = [], []
    for _ in range(500):  # 20 s of sim time, hovering on the pads
        fleet.step()
        v = fleet.vehicles[0]
        assert v.measured is not None
        (px, py, pz), _vel, t = v.measured
        hx, hy, hz = v.home
        errs.append((px - hx, py - hy, pz - hz))
        lags.append(fleet.sim_time - t)
        ms, ned, _ = v._position(fleet.sim_time)
        assert ms == round((t - v.boot_time) * 1000)  # stamped when sampled, not when sent
        assert ned == pytest.approx((px - hx, py - hy, -(pz - hz)))  # the reading, in NED
    e = np.asarray(errs)
    rms = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    # rtk: 1 cm white + 1.5 cm wandering bias per axis, 1.5x vertically: ≈ 3.4 cm in all
    assert 0.01 < rms < 0.08
    lag = np.asarray(lags[10:])  # once the first fix has come through
    assert lag.min() >= 0.04 - 1e-9  # 40 ms late at the least, held up to a 20 Hz period
    assert lag.max() <= 0.04 + 0.05 + 1e-9


def test_a_sensor_whose_fix_and_velocity_differ_cannot_be_the_sitls_telemetry() -> None:
    with pytest.raises(ConfigError) as e:
        check_telemetry_sensor("rtk-10hz")
    assert e.value.where == "--sensor"
    assert "one rate and one latency" in str(e.value.why)
    assert check_telemetry_sensor("rtk,lat=0.06").latency_s == pytest.approx(0.06)


async def test_the_agent_steps_its_law_every_tick_on_the_estimate(tmp_path: Path) -> None:
    """Through 20 Hz fixes 40 ms late the agent without an estimator steps on each
    sample (20 a second); with one it steps every 50 Hz tick, on the estimate."""
    show = short_show(5.0)
    async with SimFleet(fleet_config(show, Flavour.PX4, sensor="rtk")) as fleet:
        agent, _ = make_agent(fleet.api_ports[0], 1, show, 3.0, log_dir=tmp_path, sensor="rtk")
        async with asyncio.timeout(slow(30)):
            code = await agent.run()
    assert code == 0, agent.stats.failsafes
    assert str(agent.life.history[-1].new) == "landed"
    with (tmp_path / "agent-1.control.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "show"]
    t = np.array([float(r["t"]) for r in rows])
    assert t.size / (t.max() - t.min()) > 40.0  # 50 Hz, less the loaded machine's misses
    err = np.asarray(agent.stats.track_err)
    assert float(np.sqrt(np.mean(err[err.size // 4 :] ** 2))) < 0.3
