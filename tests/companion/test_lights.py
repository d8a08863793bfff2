"""LED cues: the show's colour for one slot, sent on change and refreshed."""

from __future__ import annotations

from companion.lights import LightCue
from shared.show import compile_show, parse_show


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
    cue._last = None
    assert cue.due(99.0, now=0.01) is None  # too soon after the last send
    assert cue.due(99.0, now=0.1) == (0, 0, 255)  # after the end: the last colour
