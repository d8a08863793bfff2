"""The full-stack rehearsal scores the recorded track with the fast rehearsal's rules:
closest approach between samples, pairs with a drone in the air, the minimum altitude."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shared.show.evaluate import compile_show
from shared.show.load import parse_show
from sim.fullstack.scoring import Track, score_track
from tests.support.shows import short_show


def test_the_track_is_scored_between_samples_and_for_the_minimum_altitude() -> None:
    doc = json.loads(short_show(8.0, drones=2))
    doc["limits"] = {"min_altitude": 3.0}
    show = parse_show(json.dumps(doc))
    cs = compile_show(show)
    t = np.arange(0.0, 8.0, 0.1)
    pos = np.zeros((t.size, 2, 3))
    x = (t - 4.05) * 8.0  # head-on at 16 m/s relative, 0.3 m apart, between two samples
    pos[:, 0, 0], pos[:, 1, 0] = x, -x
    pos[:, 0, 1], pos[:, 1, 1] = 0.15, -0.15
    pos[..., 2] = 10.0
    pos[10, 0, 2] = 2.0  # 24 m from the homes, 2 m up
    tr = Track(t, pos, np.zeros_like(pos), np.ones((t.size, 2), dtype=bool))
    r = score_track(show, cs, tr)
    assert r["min_separation_m"] == pytest.approx(0.3, abs=1e-6)
    assert r["min_separation_t_s"] == pytest.approx(4.05, abs=0.01)
    assert r["separation_violations"] >= 1
    assert r["min_altitude_m"] == pytest.approx(2.0)
