"""LED cues: the show's colour for one slot, sent on change and refreshed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.lights import LightCue
from shared.show import compile_show, parse_show
from shared.show.interp import make_interpolant


def _show() -> dict:
    return {
        "format": "skyform-show/1",
        "name": "lights",
        "drones": 2,
        "duration": 10.0,
        "leader": {"keyframes": [{"t": 0, "pos": [0, 0, 10]}]},
        "formations": {"keyframes": [{"t": 0, "offsets": [[0, 0, 0], [0, 3, 0]]}]},
        "lights": {
            "interp": "step",
            "keyframes": [
                {"t": 0, "colors": [[255, 0, 0], [0, 0, 255]]},
                {"t": 5, "colors": [[0, 255, 0], [0, 0, 255]]},
            ],
        },
    }


def test_sends_on_change_and_refreshes() -> None:
    cs = compile_show(parse_show(_show()))
    cue = LightCue(cs.rows([0]), refresh_s=2.0)
    assert cue.due(0.0, now=100.0) == (255, 0, 0)
    assert cue.due(0.5, now=100.5) is None  # unchanged
    assert cue.due(2.6, now=102.6) == (255, 0, 0)  # periodic refresh
    assert cue.due(5.0, now=105.0) == (0, 255, 0)  # the keyframe's change
    assert cue.due(5.01, now=105.01) is None


def test_rate_limited_and_clamped_to_the_show() -> None:
    cs = compile_show(parse_show(_show()))
    cue = LightCue(cs.rows([1]), min_interval_s=0.05)
    assert cue.due(-3.0, now=0.0) == (0, 0, 255)  # before t = 0: the first colour
    assert cue.due(99.0, now=0.01) is None  # too soon after the last send
    fresh = LightCue(cs.rows([1]), min_interval_s=0.05)
    assert fresh.due(99.0, now=0.1) == (0, 0, 255)  # after the end: the last colour


def _faded(interp: str, seed: int) -> dict:
    """Three drones, 12 light keyframes drawn from a few colours so that runs repeat."""
    rng = np.random.default_rng(seed)
    palette = [[255, 0, 0], [0, 255, 0], [10, 20, 30]]
    keys = [
        {"t": float(t), "colors": [palette[int(rng.integers(3))] for _ in range(3)]}
        for t in np.cumsum(rng.uniform(0.3, 2.0, 12)) - 0.3
    ]
    show = _show()
    show["drones"] = 3
    show["duration"] = 30.0
    show["formations"] = {"keyframes": [{"t": 0, "offsets": [[0, 0, 0], [0, 3, 0], [0, 6, 0]]}]}
    show["lights"] = {"interp": interp, "keyframes": keys}
    return show


@pytest.mark.parametrize("interp", ["step", "linear"])  # the show format's light interps
@pytest.mark.parametrize("seed", range(3))
def test_skipping_steady_stretches_sends_what_evaluating_every_tick_sends(
    interp: str, seed: int
) -> None:
    """The cue skips evaluation while a colour provably holds; what it sends is what a cue
    evaluating the show at every tick sends (same colours, same ticks)."""
    cs = compile_show(parse_show(_faded(interp, seed)))
    ts = np.arange(-1.0, 16.0, 0.02)  # past the last keyframe (≤ 14.2 s here)
    for row in range(3):
        one = cs.rows([row])
        cue = LightCue(one)
        last, last_at, want = None, -1e18, []
        got = []
        for t in ts:
            now = 1000.0 + t
            got.append(cue.due(float(t), now))
            # every tick: the colour, then the same send rules
            c = one.colors(min(max(float(t), 0.0), one.duration))[0]
            rgb = (int(c[0]), int(c[1]), int(c[2]))
            since = now - last_at
            if since >= cue.min_interval_s and (rgb != last or since >= cue.refresh_s):
                last, last_at = rgb, now
                want.append(rgb)
            else:
                want.append(None)
        assert got == want


@pytest.mark.parametrize("interp", ["step", "linear", "smooth"])
def test_steady_until_is_where_the_value_next_changes(interp: str) -> None:
    times = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    vals = np.array([[1.0], [1.0], [1.0], [2.0], [2.0]])
    f = make_interpolant(interp, times, vals)
    hold = interp == "step"
    assert f.steady_until(-5.0) == (3.0 if hold else 2.0)  # before the first keyframe
    assert f.steady_until(0.5) == (3.0 if hold else 2.0)
    assert f.steady_until(2.5) == (3.0 if hold else 2.5)  # step holds 1 until 3
    assert f.steady_until(3.5) == math.inf  # the last run holds for ever
    assert f.steady_until(9.0) == math.inf
