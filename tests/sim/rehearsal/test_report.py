"""Rehearsal report numbers: error quantiles at any range, the observer error on every
plant that runs an observer, the sensor latency applied."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from shared.control.types import FleetState
from shared.show.files import load_show
from sim.physics.sensors import SensorModel, sensor_spec
from sim.rehearsal import RehearsalConfig, rehearse
from sim.rehearsal.metrics import ErrorStats
from sim.rehearsal.observer import observed_disturbance
from skyform.cli import main

DEFAULT = Path(__file__).resolve().parents[3] / "shows" / "default.json"


def test_quantiles_of_a_known_distribution_beyond_100_m() -> None:
    """Uniform 0..1000 m: p95 = 950 m, rms = 1000/√3 m (the linear 1 mm histogram used to
    stop at 100 m and gave p95 = 100.001 m, below the rms)."""
    s = ErrorStats()
    s.add(np.linspace(0.0, 1000.0, 1_000_001))
    rep = s.summary()
    assert rep["rms"] == pytest.approx(1000.0 / math.sqrt(3.0), rel=1e-6)
    assert 950.0 <= rep["p95"] <= 950.0 * (1 + 1e-4)  # upper bin edge, 0.01 % wide
    assert 500.0 <= s.quantile(0.5) <= 500.0 * (1 + 1e-4)
    assert 150.0 <= s.quantile(0.15) <= 150.0 * (1 + 1e-4)
    assert rep["p95"] >= rep["rms"]
    assert rep["max"] == 1000.0


def test_quantiles_below_100_m_to_a_millimetre_and_mixed_ranges() -> None:
    s = ErrorStats()
    s.add(np.linspace(0.0, 50.0, 500_001))
    assert s.quantile(0.95) == pytest.approx(47.5, abs=0.001)
    # 99 % of the errors at 1 cm, 1 % at 2 km, streamed in small calls (the batch path)
    mixed = ErrorStats()
    for _ in range(100):
        mixed.add(np.concatenate((np.full(990, 0.01), np.full(10, 2000.0))))
    assert mixed.quantile(0.95) == pytest.approx(0.01, abs=0.001)
    assert 2000.0 <= mixed.quantile(0.995) <= 2000.0 * (1 + 1e-4)
    # bounded memory whatever the range: 10 000 km and past it share the last bin
    far = ErrorStats()
    far.add(np.array([1e6, 1e12, math.inf]))
    assert far.hist.size < 250_000
    assert far.quantile(0.1) == pytest.approx(1e6, rel=1e-4)
    assert far.quantile(0.9) == math.inf  # past the last edge: the max


def test_a_diverged_run_reports_its_own_p95(tmp_path: Path) -> None:
    """The audit's case: two drones blown away in a 40 m/s wind, tracking rms ≈ 290 m."""
    show, out = tmp_path / "r2.json", tmp_path / "rep.json"
    assert main(["generate", "ring", "--drones", "2", "--out", str(show)]) == 0
    wind = "steady=40@0,shear=2,turb=40,gust=20@0.5"
    main(["rehearse", str(show), "--wind", wind, "--quiet", "--json", str(out)])
    t = json.loads(out.read_text())["tracking_error_m"]
    assert t["rms"] > 100.0
    assert t["rms"] <= t["p95"] <= t["max"]


def test_paper_law_observer_channels_turned_into_north_east_up() -> None:
    """``seed``'s (v, γ, χ) estimates at a drone flying east at 2 m/s, level:
    ω̂_v = 1 m/s² along the track, ω̂_γ = 0.25 rad/s (v·ω̂_γ = 0.5 m/s² up), ω̂_χ = 0.5 rad/s
    (clockwise: v·ω̂_χ = 1 m/s² towards the south)."""
    est = np.array([[0.0, 0.0, 0.0, 1.0, 0.25, 0.5]])
    out = observed_disturbance("paper", "velocity", est, np.array([[0.0, 2.0, 0.0]]))
    np.testing.assert_allclose(out, [[-1.0, 1.0, 0.5]], atol=1e-12)
    np.testing.assert_array_equal(
        observed_disturbance("smdo-dsc", "velocity", est, est[:, :3]), est[:, 3:]
    )
    np.testing.assert_array_equal(
        observed_disturbance("paper", "position", est, est[:, :3]), est[:, :3]
    )
    assert observed_disturbance("pd", None, np.zeros((1, 0)), est[:, :3]).shape == (0, 3)


@pytest.mark.parametrize(
    ("controller", "plant", "key"),
    [
        ("paper", "multirotor", "observer_error_mps2"),
        ("smdo-dsc", "paper", "observer_error_mps"),
        ("paper", "paper", "observer_error_mps"),
        ("dsc", "paper", None),
    ],
)
def test_observer_error_wherever_an_observer_runs(
    controller: str, plant: str, key: str | None
) -> None:
    """Was n/a unless smdo-dsc on the multirotor: now on each plant, in the channel its wind
    enters (the multirotor's velocity channel, m/s²; the seed plant's position channel, m/s)."""
    show = load_show(str(DEFAULT))
    res = rehearse(
        show, RehearsalConfig(controller=controller, plant=plant, wind="steady=5@270", rate=10)
    )
    rep = res.report.to_json()
    others = {"observer_error_mps2", "observer_error_mps"} - {key}
    assert all(rep[k] is None for k in others)
    if key is None:  # dsc: the observer is off
        assert res.observed.shape == (0, 3)
        return
    up = res.airborne
    e = res.observed[up] - res.disturbance[up]
    assert rep[key] == pytest.approx(math.sqrt(float((e * e).sum(axis=1).mean())), abs=1e-4)
    if plant == "paper":
        # the seed plant's position channel disturbance is the air velocity at the drone: the
        # 5 m/s wind, plus a neighbour's downwash where one flies above it; and the observers
        # follow it: the error is a small part of it
        np.testing.assert_allclose(res.disturbance[up], res.air[up])
        assert float(np.median(np.linalg.norm(res.disturbance[up], axis=1))) == pytest.approx(
            5.0, abs=0.05
        )
        assert rep[key] < 1.0


def test_the_multirotor_observer_is_scored_against_drag_plus_the_autopilot_integral() -> None:
    """In a steady wind the plant's velocity integral takes the drag out, and the observer
    rightly estimates almost nothing: scored against the drag alone (1.25 m/s² here) it read
    as a 1 m/s² error of an observer that is right."""
    show = load_show(str(DEFAULT))
    res = rehearse(show, RehearsalConfig(wind="steady=5@270", rate=25))
    up = res.airborne
    late = up & (np.arange(up.size) > up.size // 2)  # the integral has settled
    drag = np.linalg.norm(res.disturbance[late], axis=1)
    assert float(np.median(drag)) < 0.3  # drag + integral: near 0 once settled
    assert res.report.observer_error_mps2 < 0.3


@pytest.mark.parametrize(("latency", "applied"), [(0.01, 0.02), (0.03, 0.04), (0.05, 0.06)])
def test_latency_rounds_half_up_to_whole_steps(latency: float, applied: float) -> None:
    """At 50 Hz (20 ms steps): round()'s half to even made 10 ms no latency and 50 ms 40 ms."""
    m = SensorModel(sensor_spec("rtk", latency), 1, 0.02, np.random.default_rng(0))
    assert m.latency_s == pytest.approx(applied)
    spec = sensor_spec("none", latency)
    m = SensorModel(spec, 1, 0.02, np.random.default_rng(0))
    seen = []
    for k in range(6):
        st = FleetState(pos=np.full((1, 3), float(k)), vel=np.zeros((1, 3)))
        seen.append(float(m.measure(0.02 * k, st).pos[0, 0]))
    steps = round(applied / 0.02)
    assert seen[steps:] == [float(k) for k in range(6 - steps)]


def test_report_states_the_latency_applied() -> None:
    show = load_show(str(DEFAULT))
    # 50 ms at 10 Hz: half a step, rounded up to one (round() made it none)
    rep = rehearse(show, RehearsalConfig(sensor="rtk", latency_s=0.05, rate=10, record=False))
    assert rep.report.latency_s == pytest.approx(0.1)


@pytest.mark.parametrize("plant", ["multirotor", "arducopter"])
def test_noisy_rtk_velocities_keep_the_commands_within_the_acceleration_limit(plant: str) -> None:
    """A velocity measured with 3 cm/s of noise (rtk): step 2's own feedback put it into
    every setpoint, 23 % of the multirotor's command steps over max_accel·dt; the law
    leaves step 2 to the vehicle's loop and stays within it, tracking to a few cm."""
    show = load_show(Path(__file__).resolve().parents[3] / "tests" / "wire" / "short-5.json")
    rep = rehearse(
        show, RehearsalConfig(plant=plant, sensor="rtk", wind="steady=6@270,turb=moderate")
    ).report.to_json()
    assert rep["accel_over"] < 0.01
    assert rep["ticks_at_limit"] < 0.02
    assert rep["tracking_error_m"]["rms"] < 0.12
