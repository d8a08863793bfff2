"""The rehearsal's safety numbers: separation between samples and next to parked drones,
the minimum altitude away from the homes, and what the sensors hand the controller."""

from __future__ import annotations

from typing import Any

import numpy as np

from shared.show import parse_show
from shared.show.evaluate import compile_show
from shared.show.model import Show
from sim.physics.plant import PaperPlant
from sim.physics.sensors import SensorModel, sensor_spec
from sim.rehearsal import RehearsalConfig, planned_separation, rehearse
from sim.rehearsal.verdict import judge

_LIMITS = {"min_separation": 1.0, "max_speed_xy": 8, "max_speed_up": 4, "max_speed_down": 3,
           "max_accel": 4, "max_altitude": 120, "min_altitude": 0}  # fmt: skip
_FENCE = {"polygon": [[-50, -50], [-50, 50], [50, 50], [50, -50]]}


def _show(leader: list[dict[str, Any]], offsets: list[dict[str, Any]], **limits: float) -> Show:
    return parse_show(
        {
            "format": "skyform-show/1",
            "name": "t",
            "drones": len(offsets[0]["offsets"]),
            "duration": float(leader[-1]["t"]),
            "leader": {"interp": "smooth", "keyframes": leader},
            "formations": {"interp": "smooth", "keyframes": offsets},
            "limits": {**_LIMITS, **limits},
            "geofence": _FENCE,
            "topology": {"kind": "complete", "pinned": "all"},
        }
    )


_CLIMB = [{"t": 0, "pos": [0, 0, 0]}, {"t": 8, "pos": [0, 0, 10]},
          {"t": 32, "pos": [0, 0, 10]}, {"t": 40, "pos": [0, 0, 0]}]  # fmt: skip


def _crossing(miss: float) -> Show:
    """Two drones swap sides head-on at 10 m, ``miss`` m apart sideways, passing each
    other at t = 20.08 s: between two 5 Hz samples, at ~7.5 m/s relative."""
    a, b = [[0, -20, 0], [miss, 20, 0]], [[0, 20, 0], [miss, -20, 0]]
    return _show(_CLIMB, [{"t": 0, "offsets": a}, {"t": 15.08, "offsets": a},
                          {"t": 25.08, "offsets": b}])  # fmt: skip


def test_a_crossing_between_samples_is_seen_flown_and_planned() -> None:
    show = _crossing(0.3)
    planned = planned_separation(compile_show(show))
    assert planned.distance < 0.31
    assert abs(planned.t - 20.08) < 0.05
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    assert rep["min_separation_m"] < 0.35  # was 1.43 m from the 5 Hz samples
    assert rep["planned_min_separation_m"] < 0.31
    assert abs(rep["min_separation_t_s"] - 20.08) < 0.2
    assert rep["separation_violations"] > 0
    v = judge(rep, show.limits)
    assert v["pass"] is False
    assert any(f.startswith("separation 0.") for f in v["findings"])
    # the same choreography passing 3 m apart is fine
    wide = _crossing(3.0)
    ok = rehearse(wide, RehearsalConfig(record=False)).report.to_json()
    assert 2.7 < ok["min_separation_m"] < 3.2
    assert ok["separation_violations"] == 0
    assert judge(ok, wide.limits)["pass"] is True


def test_a_drone_hovering_next_to_a_parked_one_is_a_separation_loss() -> None:
    # drone 1 stays on its pad; drone 2 takes off 5 m away and hovers 0.73 m from it
    near = [[0, 0, 0], [0.2, 0, 0.7]]
    show = _show(
        [{"t": 0, "pos": [0, 0, 0]}, {"t": 20, "pos": [0, 0, 0]}],
        [{"t": 0, "offsets": [[0, 0, 0], [5, 0, 0]]}, {"t": 5, "offsets": [[0, 0, 0], [5, 0, 3]]},
         {"t": 10, "offsets": near}, {"t": 15, "offsets": near},
         {"t": 20, "offsets": [[0, 0, 0], [5, 0, 0]]}],
        min_separation=1.5,
    )  # fmt: skip
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    assert rep["planned_min_separation_m"] is not None
    assert rep["planned_min_separation_m"] < 0.75
    assert rep["min_separation_m"] is not None
    assert rep["min_separation_m"] < 0.8
    assert judge(rep, show.limits)["pass"] is False


def test_drones_parked_side_by_side_on_their_pads_are_no_conflict() -> None:
    # drones 1 and 2 stand 1 m apart on their pads all show; drone 3 flies 6 m away
    park = [[0, 0, 0], [1, 0, 0]]
    show = _show(
        [{"t": 0, "pos": [0, 0, 0]}, {"t": 20, "pos": [0, 0, 0]}],
        [{"t": 0, "offsets": [*park, [6, 0, 0]]}, {"t": 8, "offsets": [*park, [6, 0, 5]]},
         {"t": 12, "offsets": [*park, [6, 0, 5]]}, {"t": 20, "offsets": [*park, [6, 0, 0]]}],
        min_separation=1.5,
    )  # fmt: skip
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    assert rep["separation_violations"] == 0
    assert rep["min_separation_m"] is not None
    assert rep["min_separation_m"] > 4.5  # drone 3 from drone 2, never the parked pair
    assert rep["planned_min_separation_m"] > 4.9
    assert judge(rep, show.limits)["pass"] is True


def _dip(low: float, min_altitude: float) -> Show:
    """Climb to 15 m at the homes, fly 30 m out and down to ``low`` m, back and land."""
    leader = [{"t": 0, "pos": [0, 0, 0]}, {"t": 8, "pos": [0, 0, 15]},
              {"t": 16, "pos": [30, 0, low]}, {"t": 24, "pos": [30, 0, low]},
              {"t": 32, "pos": [0, 0, 15]}, {"t": 40, "pos": [0, 0, 0]}]  # fmt: skip
    return _show(
        leader,
        [{"t": 0, "offsets": [[0, 0, 0], [0, 3, 0]]}],
        min_separation=1.5,
        min_altitude=min_altitude,
        max_speed_down=4.0,  # the dive to 2 m plans 3.5 m/s: a plan inside its limits
    )


def test_flying_below_the_minimum_altitude_away_from_the_homes_fails() -> None:
    show = _dip(2.0, 10.0)
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    assert 1.8 < rep["min_altitude_m"] < 2.2
    v = judge(rep, show.limits)
    assert v["pass"] is False
    assert any("minimum altitude" in f for f in v["findings"])
    # above the floor away from the homes: take-off and landing at the homes are allowed
    high = _dip(12.0, 10.0)
    ok = rehearse(high, RehearsalConfig(record=False)).report.to_json()
    assert 11.8 < ok["min_altitude_m"] < 12.2
    assert judge(ok, high.limits)["pass"] is True


def test_a_report_without_the_minimum_altitude_is_still_judged() -> None:
    show = _dip(12.0, 10.0)
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    rep.pop("min_altitude_m")  # a report from elsewhere (the wire rehearsal) may lack it
    v = judge(rep, show.limits)
    assert v["pass"] is True
    assert any("not judged" in f for f in v["findings"])


def test_sensors_measure_the_seed_plants_air_velocity() -> None:
    p = PaperPlant(np.array([[0.0, 0.0, 10.0]]))
    p.v[:] = 5.0
    p._ground[:] = False
    p._wind = np.array([[0.0, 4.0, 0.0]])
    st = p.state()
    assert st.air_vel is not None
    for name in ("rtk", "gps"):
        m = SensorModel(sensor_spec(name), 1, 0.02, np.random.default_rng(0)).measure(0.0, st)
        assert m.air_vel is not None
        np.testing.assert_allclose(m.air_vel, st.air_vel, atol=0.5)
        np.testing.assert_allclose(m.own_vel, st.air_vel, atol=0.5)  # not the ground velocity
        np.testing.assert_allclose(m.air_vel - st.air_vel, m.vel - st.vel)  # the same noise
    clean = SensorModel(sensor_spec("none"), 1, 0.02, np.random.default_rng(0)).measure(0.0, st)
    assert clean.air_vel is st.air_vel
