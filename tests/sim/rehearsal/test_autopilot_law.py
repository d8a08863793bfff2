"""The law flown through the ArduCopter model (sim.physics.autopilot_model), designed for it.

ArduCopter steers its own velocity target towards the setpoint within 2.5 m/s² (1 m/s²
vertically) and 5 m/s³: the law tuned on an ideal velocity loop, whose setpoint feeds the
measured velocity back (k2 = 6 through a 0.35 s lag), falls into a limit cycle there, as
it did on the real autopilot (8 m RMS). Designed for it (shared.control.design: the
autopilot closes step 2, the law's acceleration goes as feed-forward, the observer's model
saturates and jerk-limits as the autopilot does), it tracks to centimetres.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from shared.control.gains import Gains
from shared.show.load import parse_show
from sim.rehearsal import RehearsalConfig, rehearse

DEFAULT = Path("shows/default.json").read_text()


def test_the_designed_law_tracks_through_arducopter_without_cycling() -> None:
    rep = rehearse(
        parse_show(DEFAULT), RehearsalConfig(plant="arducopter", record=False)
    ).report.to_json()
    assert rep["tracking_error_m"]["rms"] < 0.03  # 0.9 cm measured
    assert rep["ticks_at_limit"] < 0.02
    assert rep["accel_over"] < 0.01
    assert rep["separation_violations"] == 0


def test_the_ideal_loops_tuning_cycles_through_arducopter(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same rehearsal with the gains tuned on the ideal velocity loop (Gains())."""
    import sim.rehearsal.engine

    monkeypatch.setattr(sim.rehearsal.engine, "autopilot_gains", lambda *a, **k: Gains())
    rep = rehearse(
        parse_show(DEFAULT), RehearsalConfig(plant="arducopter", record=False)
    ).report.to_json()
    assert rep["tracking_error_m"]["rms"] > 1.0  # 13 m measured


def test_rtk_in_wind_through_arducopter_stays_near_the_sensor_floor() -> None:
    cfg = RehearsalConfig(
        plant="arducopter", wind="steady=6@270,turb=moderate", sensor="rtk-10hz", record=False
    )
    rep = rehearse(parse_show(DEFAULT), cfg).report.to_json()
    rms, floor = rep["tracking_error_m"]["rms"], rep["sensor_floor_m"]
    assert rms < 0.05  # 2.4 cm measured, floor 3.4 cm
    assert rms < 1.5 * floor
    assert rep["separation_violations"] == 0
    assert rep["accel_over"] < 0.01


def test_the_rehearsal_raises_the_autopilots_limits_to_the_shows() -> None:
    """As `skyform agent --set-limits` does: a stock ArduCopter climbs at 1 m/s² where this
    plan asks 2.3, and at stock values the fleet trailed its plan by 97 cm."""
    show = parse_show(Path("tests/wire/short-5.json").read_text())
    rep = rehearse(show, RehearsalConfig(plant="arducopter", record=False)).report.to_json()
    assert rep["autopilot_params"]["WPNAV_ACCEL_Z"] == 400.0  # cm/s², the show's 4 m/s²
    assert "PSC_JERK_XY" not in rep["autopilot_params"]  # a show states no jerk limit
    assert rep["tracking_error_m"]["rms"] < 0.05  # 2.9 cm measured
    assert rep["tau_spread"] is None  # the model flies one identified response
