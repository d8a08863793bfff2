"""The --wire verdict: no pass for a run that did not fly or did not land everybody
(the exit status was 1 while the report's verdict said PASS)."""

from __future__ import annotations

from sim.wire.cli import judge_wire
from tests.test_rehearsal_verdict_edges import _show, _track, _wire_report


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
