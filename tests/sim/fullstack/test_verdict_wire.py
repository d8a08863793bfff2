"""The --wire verdict: no pass for a run that did not fly or did not land everybody
(the exit status was 1 while the report's verdict said PASS)."""

from __future__ import annotations

import numpy as np

from sim.fullstack.cli import judge_wire
from sim.fullstack.scoring import Track
from tests.sim.rehearsal.test_verdict_edges import _show, _track, _wire_report


def test_a_wire_run_that_did_not_land_everybody_or_did_not_fly_is_no_pass() -> None:
    show = _show()
    r = _wire_report(show, _track(show))
    assert judge_wire(r, show.limits)["pass"] is True
    r["landed"] = {"all": False, "count": 1, "not_landed": [2], "max_dist_from_home_m": 30.0}
    v = judge_wire(r, show.limits)
    assert v["pass"] is False
    assert v["findings"][0] == "not landed: vehicle 2 not down and disarmed at the end"
    r = _wire_report(show, _track(show))
    r["flown"], r["start_refused"] = False, {"vehicles": [2]}
    v = judge_wire(r, show.limits)
    assert v["pass"] is False
    assert v["findings"][0].startswith("not flown")


def test_the_flight_after_the_shows_end_is_judged() -> None:
    """Agent 2 killed near the end of a 40 s show: its autopilot holds it 30 m out at
    12 m and lands it there at 44-56 s, after the show's end, away from every home. The
    tracking stops at the end; the separation, breaches, speeds and altitudes did too, so
    a 1 m minimum altitude broken after it (or a fence crossed) passed."""
    show = _show(min_altitude=1.0)
    base = _track(show)
    t = np.arange(0.0, 60.0, 0.04)
    pos = np.repeat(base.pos[:1], t.size, axis=0)
    vel = np.zeros_like(pos)
    late = t >= 44.0
    pos[late, 1, 2] = np.maximum(12.0 - (t[late] - 44.0), 0.0)  # 1 m/s down to the ground
    vel[late & (pos[:, 1, 2] > 0.0), 1, 2] = -1.0
    landing = Track(t, pos, vel, np.ones((t.size, 2), dtype=bool))
    r = _wire_report(show, landing)
    assert r["window_s"] == [2.0, 40.0]
    assert r["min_altitude_m"] == 0.0
    v = judge_wire(r, show.limits)
    assert v["pass"] is False, v
    assert any("away from the homes" in f for f in v["findings"]), v
    # drifting out of the fence while held, after the end
    pos = np.repeat(base.pos[:1], t.size, axis=0)
    pos[late, 1, 1] = 3.0 + 5.0 * (t[late] - 44.0)  # to y = 63 m, the fence at 50 m
    r = _wire_report(show, Track(t, pos, np.zeros_like(pos), landing.armed))
    assert r["geofence_breaches"] > 0
    assert judge_wire(r, show.limits)["pass"] is False
