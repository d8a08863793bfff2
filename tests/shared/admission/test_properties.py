"""Property tests: random valid shows validate; single-field corruptions are rejected by name."""

from __future__ import annotations

import copy
import json
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared.admission import admit_bytes
from tests.support.shows import hover


@st.composite
def valid_shows(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.integers(1, 4))
    alt = draw(st.floats(5.0, 40.0))
    climb = draw(st.floats(max(alt / 1.4, 10.0), 40.0))  # peak climb 1.875·alt/climb
    hold = draw(st.floats(1.0, 20.0))
    d = hover(n)
    d["leader"]["keyframes"] = [
        {"t": 0, "pos": [0, 0, 0]},
        {"t": climb, "pos": [0, 0, alt]},
        {"t": climb + hold, "pos": [0, 0, alt]},
        {"t": 2 * climb + hold, "pos": [0, 0, 0]},
    ]
    d["duration"] = 2 * climb + hold
    d["limits"] = {"max_speed_xy": 8.0}
    d["topology"] = {"kind": "knn", "k": 2, "pinned": "all"}
    return d


_FAST = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_FAST
@given(valid_shows())
def test_random_valid_shows_validate(d: dict[str, Any]) -> None:
    show, rep = admit_bytes(json.dumps(d).encode(), "p.json")
    assert show is not None
    assert rep.admitted, [f.message for f in rep.errors]


_CORRUPTIONS: list[tuple[str, Any]] = [
    ("duration", -1.0),
    ("duration", "long"),
    ("drones", 0),
    ("name", ""),
    ("format", "skyform-show/9"),
    ("leader.keyframes[1].t", -5.0),
    ("leader.keyframes[1].pos", [0, 0]),
    ("leader.keyframes[2].pitch_deg", 120.0),
    ("formations.keyframes[0].offsets[0]", [0, "a", 0]),
    ("formations.interp", "cubic"),
    ("limits.max_speed_xy", 0.0),
    ("limits.min_separation", -1.0),
    ("geofence.polygon", [[0, 0], [1, 1]]),
    ("topology.k", 0),
]


def _set(d: dict[str, Any], path: str, value: Any) -> None:
    parts: list[str | int] = []
    for p in path.split("."):
        name, *idx = p.replace("]", "").split("[")
        parts.append(name)
        parts.extend(int(i) for i in idx)
    obj: Any = d
    for p in parts[:-1]:
        obj = obj[p]
    obj[parts[-1]] = value


@_FAST
@given(valid_shows(), st.sampled_from(_CORRUPTIONS))
def test_single_field_corruption_is_rejected_naming_it(
    d: dict[str, Any], corruption: tuple[str, Any]
) -> None:
    path, value = corruption
    bad = copy.deepcopy(d)
    _set(bad, path, value)
    show, rep = admit_bytes(json.dumps(bad).encode(), "p.json")
    assert show is None
    assert not rep.admitted
    top = path.split(".")[0].split("[")[0]
    named = [f for f in rep.errors if (f.field or "").startswith(top) or path in f.message]
    assert named, [f.message for f in rep.errors]
