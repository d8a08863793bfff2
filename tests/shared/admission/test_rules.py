"""Each admission rule: a passing and a failing case."""

from __future__ import annotations

import copy
import json
from typing import Any

import pytest

from shared.admission import AdmissionConfig, admit, admit_bytes
from shared.show import parse_show
from tests.support.shows import hover


def rules(d: dict[str, Any], cfg: AdmissionConfig | None = None) -> dict[str, str]:
    rep = admit(parse_show(d), cfg)
    return {f.rule: f.severity for f in rep.findings}


def test_hover_passes_every_rule() -> None:
    rep = admit(parse_show(hover()))
    assert rep.admitted, rep.findings
    assert rep.findings == []


def _leader(d: dict[str, Any], alt: float, t_up: float = 12.0) -> dict[str, Any]:
    d = copy.deepcopy(d)
    k = d["leader"]["keyframes"]
    k[1] = {"t": t_up, "pos": [0, 0, alt]}
    k[2]["pos"] = [0, 0, alt]
    return d


@pytest.mark.parametrize(
    ("mutate", "rule"),
    [
        (lambda d: _leader(d, 10, t_up=2.0), "kinematics.climb"),
        (lambda d: _leader(d, 130, t_up=12.0), "kinematics.altitude_max"),
        (lambda d: {**d, "geofence": {"polygon": [[-4, -4], [-4, 4], [4, 4], [4, -4]]}},
         "geofence.margin"),
        (lambda d: {**d, "limits": {"min_separation": 7.0}}, "separation.min_distance"),
    ],
)  # fmt: skip
def test_failing_cases(mutate: Any, rule: str) -> None:
    r = rules(mutate(hover()))
    assert r.get(rule) == "error", r


def test_horizontal_speed_and_accel() -> None:
    d = hover()
    d["leader"]["keyframes"][2] = {"t": 20, "pos": [0, 0, 10]}
    d["leader"]["keyframes"].insert(3, {"t": 22, "pos": [20, 0, 10]})
    d["leader"]["keyframes"].insert(4, {"t": 28, "pos": [0, 0, 10]})
    d["geofence"]["polygon"] = [[-60, -60], [-60, 60], [60, 60], [60, -60]]
    r = rules(d)
    assert r["kinematics.speed_xy"] == "error", r
    assert r["kinematics.accel"] == "error", r


def test_descent_and_headroom_warning() -> None:
    d = hover()
    d["leader"]["keyframes"][3]["t"] = 31.0  # 10 m in 3 s: peak 6.25 m/s down
    assert rules(d)["kinematics.descent"] == "error"
    d["leader"]["keyframes"][3]["t"] = 35.0  # peak ≈ 2.7 m/s: > 80 % of 3 m/s
    r = rules(d)
    assert r.get("feasibility.descent") == "warning", r
    assert "kinematics.descent" not in r, r
    assert admit(parse_show(d)).admitted


def test_min_altitude_band() -> None:
    d = hover(limits={"min_altitude": 12.0})
    assert rules(d).get("kinematics.altitude_min") is None  # over its home the whole time
    d["leader"]["keyframes"][2]["pos"] = [10, 0, 10]
    d["leader"]["keyframes"][1]["pos"] = [10, 0, 10]
    assert rules(d)["kinematics.altitude_min"] == "error"


def test_ground_drones_are_excluded_from_separation() -> None:
    d = hover()
    d["formations"]["keyframes"] = [
        {"t": 0, "offsets": [[0, 0, 0], [0.8, 0, 0], [3, 3, 0], [-3, 3, 0]]}
    ]
    r = rules(d)
    assert r.get("separation.min_distance") == "error"  # 0.8 m apart in the air
    # but 0.8 m on the ground alone is fine: sit still the whole show
    d["leader"]["keyframes"] = [{"t": 0, "pos": [0, 0, 0]}]
    assert "separation.min_distance" not in rules(d)


def test_a_drone_beside_a_parked_one_is_a_separation_loss() -> None:
    """Drone 2 hovers 0.73 m from drone 1, which never leaves its pad: only a pair with
    both drones on the ground is left out, so this is a conflict."""
    d = hover()
    d["leader"]["keyframes"] = [{"t": 0, "pos": [0, 0, 0]}]
    homes = d["formations"]["keyframes"][0]["offsets"]
    near = [list(o) for o in homes]
    near[1] = [homes[0][0] + 0.2, homes[0][1], 0.7]
    d["formations"]["keyframes"] = [
        {"t": 0, "offsets": homes}, {"t": 14, "offsets": near},
        {"t": 26, "offsets": near}, {"t": 40, "offsets": homes},
    ]  # fmt: skip
    r = rules(d)
    assert r.get("separation.min_distance") == "error", r
    near[1] = [homes[0][0] + 2.0, homes[0][1], 0.7]  # 2 m away: fine
    assert "separation.min_distance" not in rules(d)


def test_takeoff_and_landing_at_home() -> None:
    d = hover()
    d["leader"]["keyframes"][0]["pos"] = [0, 0, 2]
    assert rules(d)["takeoff.on_ground"] == "error"
    d = hover()
    d["leader"]["keyframes"][3]["pos"] = [15, 0, 0]
    assert rules(d)["landing.at_home"] == "error"


def test_energy_warn_and_reject() -> None:
    d = hover()
    assert "energy.flight_time" not in rules(d, AdmissionConfig(battery_endurance=60))
    assert rules(d, AdmissionConfig(battery_endurance=36))["energy.flight_time"] == "warning"
    assert rules(d, AdmissionConfig(battery_endurance=20))["energy.flight_time"] == "error"


def test_topology_must_reach_leader() -> None:
    d = hover(topology={"kind": "edges", "edges": [[1, 2, 1.0], [3, 4, 1.0]], "pinned": [1]})
    assert rules(d)["structure.topology"] == "error"


def test_structure_errors_name_the_field() -> None:
    d = hover()
    d["formations"]["keyframes"][0]["offsets"][1][0] = "x"
    show, rep = admit_bytes(json.dumps(d).encode(), "bad.json")
    assert show is None
    assert not rep.admitted
    assert any(f.field and "formations.keyframes[0].offsets[1]" in f.field for f in rep.findings)


def test_finding_fields() -> None:
    rep = admit(parse_show(_leader(hover(), 130)))
    f = next(f for f in rep.findings if f.rule == "kinematics.altitude_max")
    assert f.drones
    assert f.t is not None
    assert f.value is not None
    assert f.value > 120
    assert f.limit == 120.0
    assert "drone" in f.message
    assert "limits.max_altitude" in f.message


def _pair(offsets: list[tuple[float, list[list[float]]]], **over: Any) -> dict[str, Any]:
    """Two drones on linear formation keyframes (t, offsets) under a fixed leader."""
    d = hover(2, duration=offsets[-1][0], **over)
    d["leader"]["keyframes"] = [{"t": 0, "pos": [0, 0, 0]}]
    d["formations"] = {
        "interp": "linear",
        "keyframes": [{"t": t, "offsets": o} for t, o in offsets],
    }
    return d


def _parked(gap: float) -> dict[str, Any]:
    """Two drones that sit on their homes, gap m apart, the whole show."""
    return _pair([(0, [[0, 0, 0], [gap, 0, 0]]), (10, [[0, 0, 0], [gap, 0, 0]])])


def test_homes_are_held_a_ground_spacing_apart() -> None:
    assert admit(parse_show(_parked(1.0))).admitted  # what operators lay out
    r = rules(_parked(0.3))
    assert r["takeoff.home_spacing"] == "error", r
    assert r["landing.occupied"] == "error", r  # they also end there
    assert rules(_parked(0.3), AdmissionConfig(ground_spacing=0.25)) == {}
    rep = admit(parse_show(_pair([(0, [[0, 0, 0]] * 2), (10, [[0, 0, 0]] * 2)])))
    f = next(f for f in rep.errors if f.rule == "takeoff.home_spacing")
    assert (f.drones, f.value, f.t) == ([1, 2], 0.0, 0.0)


# drone 2 flies over drone 1, which has landed at home, and lands on it
_ON_TOP = [
    (0, [[0, 0, 0], [0, 4, 0]]),
    (10, [[0, 0, 5], [0, 4, 5]]),
    (20, [[0, 0, 0], [0, 4, 5]]),
    (35, [[0, 0, 0], [0, 0, 5]]),
    (50, [[0, 0, 0], [0, 0, 0]]),
    (60, [[0, 0, 0], [0, 0, 0]]),
]
# the two swap homes at 5 m and land on each other's (now free) homes
_SWAP = [
    (0, [[0, 0, 0], [0, 6, 0]]),
    (10, [[0, 0, 5], [0, 6, 10]]),
    (30, [[0, 6, 5], [0, 0, 10]]),
    (40, [[0, 6, 5], [0, 0, 5]]),
    (55, [[0, 6, 0], [0, 0, 0]]),
    (60, [[0, 6, 0], [0, 0, 0]]),
]


def test_landing_on_an_occupied_spot_is_rejected() -> None:
    rep = admit(parse_show(_pair(_ON_TOP)))
    f = next(f for f in rep.errors if f.rule == "landing.occupied")
    assert f.drones == [1, 2]
    assert f.value == 0.0
    assert "landing.other_home" not in {w.rule for w in rep.warnings}
    # both within 1 m of drone 1's home, 0.9 m apart: still one home for two drones
    near = [*_ON_TOP[:-2], (50, [[0, -0.45, 0], [0, 0.45, 0]]), (60, [[0, -0.45, 0], [0, 0.45, 0]])]
    f = next(f for f in admit(parse_show(_pair(near))).errors if f.rule == "landing.occupied")
    assert "home of drone 1" in f.message


def test_landing_on_a_free_home_is_a_warning() -> None:
    rep = admit(parse_show(_pair(_SWAP)))
    assert rep.admitted, rep.errors
    assert [(f.rule, f.drones) for f in rep.findings] == [("landing.other_home", [1, 2])]


def test_min_altitude_is_waived_over_any_home() -> None:
    """Landing on the other drone's home (allowed) is low near a home, not away from them."""
    lim = {"min_separation": 1.5, "min_altitude": 2.0}
    rep = admit(parse_show(_pair(_SWAP, limits=lim)))
    assert rep.admitted, rep.errors
    low = [*_SWAP[:3], (40, [[0, 3, 1.0], [0, 0, 5]]), *_SWAP[4:]]  # 1 m up, 3 m from homes
    assert rules(_pair(low, limits=lim))["kinematics.altitude_min"] == "error"


def _hop(t0: float, t1: float, dy: float, interp: str = "linear") -> dict[str, Any]:
    """Drone 1 hovers 6 m from drone 2, moves dy m towards it from t0 to t1 and back."""
    a, b = [[0, 0, 5], [0, 6, 5]], [[0, dy, 5], [0, 6, 5]]
    d = _pair([(0, [[0, 0, 0], [0, 6, 0]]), (10, a), (t0, a), (t1, b), (2 * t1 - t0, a),
               (40, a), (50, [[0, 0, 0], [0, 6, 0]])])  # fmt: skip
    d["formations"]["interp"] = interp
    return d


@pytest.mark.parametrize("interp", ["linear", "smooth"])
def test_excursions_between_samples_are_seen(interp: str) -> None:
    """Keyframe segments inside one 0.1 s step: their speed and their corners are sampled."""
    r = rules(_hop(15.01, 15.03, 6.0, interp))  # onto drone 2 and back within 15.01..15.05
    assert r.get("kinematics.speed_xy") == "error", r
    assert r.get("separation.min_distance") == "error", r
    assert admit(parse_show(_hop(15.01, 23.01, 3.0, interp))).admitted  # 3 m in 8 s


def _zigzag(step: float, amp: float) -> dict[str, Any]:
    """Drone 1 hovers at 5 m and jitters east and back every ``step`` s for 10 s, the swing
    growing from 0 to ``amp`` m and back: its net velocity change over any 0.5 s is small."""
    home, up = [[0, 0, 0], [0, 6, 0]], [[0, 0, 5], [0, 6, 5]]
    n = round(10 / step)
    kf: list[tuple[float, list[list[float]]]] = [(0, home), (10, up)]
    for k in range(n):
        dy = amp * min(k, n - k) / (n / 2) if k % 2 == 0 else 0.0
        kf.append((round(10 + step * (k + 1), 6), [[0, dy, 5], [0, 6, 5]]))
    return _pair([*kf, (30, up), (40, home)])


@pytest.mark.parametrize(("step", "amp"), [(0.05, 0.25), (0.1, 0.4)])
def test_a_zigzag_is_held_to_the_acceleration_limit(step: float, amp: float) -> None:
    """Velocity reversing by up to 8–10 m/s every keyframe (a jittery 10 or 20 Hz CSV):
    the 0.5 s mean of the acceleration vector cancels out (it was admitted with no finding,
    at 20 Hz the grid sees only one phase of it), the mean of its magnitude does not."""
    rep = admit(parse_show(_zigzag(step, amp)))
    f = next(f for f in rep.errors if f.rule == "kinematics.accel")
    assert f.drones == [1], f
    assert f.value is not None
    assert f.value > 50.0, f
    assert 10.0 < (f.t or 0.0) < 20.0, f
    assert admit(parse_show(_zigzag(step, 0.0))).admitted  # the same keyframes, no jitter


def test_a_drone_sliding_low_onto_a_parked_one_is_a_separation_loss() -> None:
    """Drone 2 slides at 0.3 m (below ground_height) from its pad onto drone 1, parked 1 m
    away, and back: both count as on the ground, so the pair was left out and the show
    admitted with no finding. Two drones on their pads are never closer than
    ground_spacing, so a low pair closer than that is a conflict."""
    home = [[0, 0, 0], [0, 1.0, 0]]
    over = [[0, 0, 0], [0, 0.0, 0.3]]
    rep = admit(parse_show(_pair([(0, home), (10, home), (12, over), (14, home), (20, home)])))
    f = next(f for f in rep.errors if f.rule == "separation.min_distance")
    assert f.drones == [1, 2], f
    assert f.value is not None
    assert f.value < 0.31, f  # the slide passes 0.29 m from it
    assert 11.0 < (f.t or 0.0) < 12.5, f
    assert "ground_spacing = 0.8 m" in f.message
    beside = [[0, 0, 0], [0, 1.0, 0.3]]  # up 0.3 m over its own pad: 1.04 m away, fine
    ok = _pair([(0, home), (10, home), (12, beside), (14, home), (20, home)])
    assert admit(parse_show(ok)).admitted
