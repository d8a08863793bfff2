"""The verdict at the edges: a number in the report (fast or --wire) rounded back onto
its limit passed a show that broke it."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import sim.rehearsal.engine as rehearsal_mod
import sim.rehearsal.stats as stats_mod
from shared.show import parse_show
from shared.show.evaluate import compile_show
from shared.show.model import Show
from sim.fullstack.scoring import Track, score_track
from sim.rehearsal import RehearsalConfig, rehearse
from sim.rehearsal.metrics import SeparationTracker, round_down, round_up
from sim.rehearsal.verdict import judge

_LIMITS = {"min_separation": 1.5, "max_speed_xy": 8, "max_speed_up": 4, "max_speed_down": 3,
           "max_accel": 4, "max_altitude": 120, "min_altitude": 0}  # fmt: skip


def _show(**limits: float) -> Show:
    """Two drones 3 m apart climb to 12 m, fly 30 m out and back, and land (40 s)."""
    leader = [{"t": 0, "pos": [0, 0, 0]}, {"t": 8, "pos": [0, 0, 12]},
              {"t": 16, "pos": [30, 0, 12]}, {"t": 24, "pos": [30, 0, 12]},
              {"t": 32, "pos": [0, 0, 12]}, {"t": 40, "pos": [0, 0, 0]}]  # fmt: skip
    return parse_show(
        {
            "format": "skyform-show/1",
            "name": "edges",
            "drones": 2,
            "duration": 40.0,
            "leader": {"interp": "smooth", "keyframes": leader},
            "formations": {"keyframes": [{"t": 0, "offsets": [[0, 0, 0], [0, 3, 0]]}]},
            "limits": {**_LIMITS, **limits},
            "geofence": {"polygon": [[-50, -50], [-50, 50], [50, 50], [50, -50]]},
            "topology": {"kind": "complete", "pinned": "all"},
        }
    )


def test_directed_rounding_never_crosses_a_limit() -> None:
    assert round_down(0.99996, 4) == 0.9999  # round() made it 1.0
    assert round_down(0.9996, 3) == 0.999
    assert round_up(8.8004, 3) == 8.801  # round() made it 8.8
    assert round_up(120.0004, 3) == 120.001
    for x in (0.3, 1.5, 2.0, 120.0, 0.1 + 0.2):  # on the grid, or float noise off it
        assert round_down(x, 4) == round(x, 4)
        assert round_up(x, 3) == round(x, 3)
    assert round_down(-0.00004, 4) == -0.0001
    assert math.isinf(round_down(math.inf, 4))


def test_fast_a_flown_separation_just_under_the_limit_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The closest approach flown came out 0.04 mm under the 1.5 m limit: the report said
    1.5 (round to 4 digits), so the verdict passed with separation_violations > 0."""

    class Closer(SeparationTracker):
        def sweep(self, pos: Any, air: Any = None) -> tuple[float, int, int, float]:
            d, i, j, s = super().sweep(pos, air)
            return min(d, 1.49996), i, j, s

    monkeypatch.setattr(rehearsal_mod, "SeparationTracker", Closer)
    show = _show()
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    assert rep["separation_violations"] > 0
    assert rep["min_separation_m"] < 1.5
    v = judge(rep, show.limits)
    assert v["pass"] is False, v
    assert any(f.startswith("separation 1.4999 m flown") for f in v["findings"]), v


def test_fast_a_minimum_altitude_just_under_the_limit_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """0.9996 m away from the homes against a 1 m minimum: the report said 1.0."""
    monkeypatch.setattr(stats_mod, "min_altitude_away", lambda *_a, **_k: 0.9996)
    show = _show(min_altitude=1.0)
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    assert rep["min_altitude_m"] < 1.0
    v = judge(rep, show.limits)
    assert v["pass"] is False, v
    assert any("0.999 m away from the homes" in f for f in v["findings"]), v


def _track(show: Show) -> Track:
    """25 Hz: both drones hovering at 12 m, 30 m out, 3 m apart, still (the plan's hold)."""
    t = np.arange(0.0, 40.0, 0.04)
    pos = np.zeros((t.size, 2, 3))
    pos[:, :, 0] = 30.0
    pos[:, 1, 1] = 3.0
    pos[..., 2] = 12.0
    return Track(t, pos, np.zeros_like(pos), np.ones((t.size, 2), dtype=bool))


def _wire_report(show: Show, tr: Track) -> dict[str, Any]:
    r = score_track(show, compile_show(show), tr)
    r.update(controller="smdo-dsc", flown=True, interrupted=False)
    r["landed"] = {"all": True, "count": 2, "not_landed": [], "max_dist_from_home_m": 0.0}
    return r


def test_wire_numbers_just_past_their_limits_fail() -> None:
    show = _show(min_altitude=1.0)
    ok = _wire_report(show, _track(show))
    assert judge(ok, show.limits)["pass"] is True
    cases = {
        "separation": lambda p, v: p.__setitem__((slice(None), 1, 1), 1.49996),
        # all along (no acceleration): 8 m/s and 4 m/s + 10 %, and 0.4 mm/s
        "speed": lambda p, v: v.__setitem__((slice(None), 0, 0), 8.8004),
        "climb": lambda p, v: v.__setitem__((slice(None), 0, 2), 4.4004),
        # between two 5 Hz breach samples, so altitude_breaches stays 0
        "altitude": lambda p, v: p.__setitem__((302, 0, 2), 120.0004),
        "min altitude": lambda p, v: p.__setitem__((302, 0, 2), 0.9996),
    }
    for name, change in cases.items():
        tr = _track(show)
        change(tr.pos, tr.vel)
        r = _wire_report(show, tr)
        assert judge(r, show.limits)["pass"] is False, (name, r)


def test_one_drone_report_says_there_is_no_pair() -> None:
    """A one-drone show (a single CSV) printed 'n/a flown (slots 0-0 at t=0.0 s)' and a
    verdict 'separation ok: None m flown, None m planned'."""
    from sim.rehearsal.text import format_report

    raw = _show().model_dump(mode="json")
    raw["drones"] = 1
    raw["formations"]["keyframes"][0]["offsets"] = [[0, 0, 0]]
    show = parse_show(raw)
    r = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    assert r["min_separation_m"] is None
    r["verdict"] = judge(r, show.limits)
    assert "separation not judged: no pair of drones" in r["verdict"]["findings"]
    text = format_report(r)
    assert "min separation   n/a (one drone)" in text
    assert "None" not in text
