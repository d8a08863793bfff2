"""Show generators: valid ``skyform-show/1`` shows of any size, with lights.

Kinds: ``demo`` (≈10 drones, two shapes, leader flying a curve), ``ring``
(a vertical ring that turns about the vertical axis), ``grid`` (a launch grid
that morphs into letters and back) and ``sphere``. Slots are matched to the
next shape by a minimum-sum-of-squares assignment so that synchronous
straight-line morphs do not cross. Beyond one circle's worth of drones a ring is
a target of concentric circles and the demo's chevron a nest of chevrons, so
every picture grows as √N; the envelope (geofence, max altitude) is sized to it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from shared.errors import ConfigError
from shared.frames import F64
from shared.show import shapes as geo

__all__ = ["KINDS", "generate"]

KINDS = ("demo", "ring", "grid", "sphere")


def _colors_hsv(n: int, hue0: float, spread: float, v: float = 1.0) -> list[list[int]]:
    h = (hue0 + spread * np.arange(n) / max(n, 1)) % 1.0
    i = np.floor(h * 6).astype(int) % 6
    f = h * 6 - np.floor(h * 6)
    p, q, t = np.zeros(n), v * (1 - f), v * f
    vv = np.full(n, v)
    r = np.choose(i, [vv, q, p, p, t, vv])
    g = np.choose(i, [t, vv, vv, q, p, p])
    b = np.choose(i, [p, p, t, vv, vv, q])
    rgb: list[list[int]] = (
        np.clip(np.rint(np.column_stack((r, g, b)) * 255), 0, 255).astype(int).tolist()
    )
    return rgb


def _solid(n: int, rgb: tuple[int, int, int]) -> list[list[int]]:
    return [list(rgb)] * n


def _show(
    name: str,
    n: int,
    duration: float,
    leader: dict[str, Any],
    shapes: Sequence[tuple[float, F64]],
    lights: Sequence[tuple[float, list[list[int]]]],
    min_sep: float,
) -> dict[str, Any]:
    return {
        "format": "skyform-show/1",
        "name": name,
        "drones": n,
        "duration": duration,
        "origin": {"lat": 47.3977, "lon": 8.5456, "alt_amsl": 488.0, "heading_deg": 0.0},
        "leader": leader,
        "formations": {
            "interp": "smooth",
            "keyframes": [{"t": t, "offsets": np.round(p, 4).tolist()} for t, p in shapes],
        },
        "lights": {
            "interp": "linear",
            "keyframes": [{"t": t, "colors": c} for t, c in lights],
        },
        "limits": {
            "min_separation": min_sep,
            "max_speed_xy": 8.0,
            "max_speed_up": 4.0,
            "max_speed_down": 3.0,
            "max_accel": 4.0,
            "max_altitude": 120.0,
            "min_altitude": 0.0,
        },
        "geofence": {"polygon": [[-150, -150], [-150, 150], [150, 150], [150, -150]]},
        "topology": {"kind": "knn", "k": 4, "pinned": "all"},
    }


def _demo(n: int) -> dict[str, Any]:
    spacing = 2.5
    grid = geo.ground_grid(n, spacing)
    if n <= _DEMO_LINE_MAX:
        ring = geo.match(grid, geo.ring(n, max(4.0, 1.2 * spacing * n / (2 * math.pi))))
        arrow = geo.match(ring, geo.arrow(n, spacing, _DEMO_LINE_MAX))
        ring, arrow = geo.widen(grid, ring, arrow)
        # Each drone home to its own spot where that way crosses nobody (2, 3, 5, 6, 9, 10,
        # 11, 14, 19 drones: the example show's 10 among them); else the matched way home,
        # as beyond 20 (at 4 drones two of them met head-on, from 12 the chevron's ends
        # crossed the grid's middle rows 0.7 m apart).
        back = grid if geo.morph_clearance(arrow, grid) >= _DEMO_SEP else geo.match(arrow, grid)
    else:  # a target and nested chevrons, ≈ √N across, and a matched way home
        ring = geo.match(grid, geo.rings(n, 1.2 * spacing, 4.0))
        arrow = geo.match(ring, geo.arrow(n, spacing, 0))
        back = geo.match(arrow, grid)
    radius = float(np.abs(ring[:, 2]).max())
    alt = max(15.0, radius + 6.0, 6.0 - float(arrow[:, 2].min()))
    # A closed loop: the structure lands where it took off (up to 20 drones each on its
    # own home; beyond, each on the home the matching gives it).
    # The picture keeps facing the audience (south of the show, looking north).
    leader = {
        "interp": "smooth",
        "orientation": "keyframes",
        "keyframes": [
            {"t": 0, "pos": [0, 0, 0]},
            {"t": 8, "pos": [0, 0, alt]},
            {"t": 18, "pos": [15, 10, alt]},
            {"t": 30, "pos": [20, 30, alt]},
            {"t": 42, "pos": [-5, 25, alt]},
            {"t": 52, "pos": [0, 0, alt]},
            {"t": 60, "pos": [0, 0, 0]},
        ],
    }
    shapes = [
        (0, grid),
        (8, grid),
        (14, ring),
        (24, ring),
        (32, arrow),
        (44, arrow),
        (52, back),
        (60, back),
    ]
    lights = [
        (0, _solid(n, (40, 40, 40))),
        (8, _solid(n, (255, 255, 255))),
        (14, _colors_hsv(n, 0.55, 0.3)),
        (24, _colors_hsv(n, 0.55, 0.3)),
        (32, _solid(n, (255, 120, 0))),
        (44, _solid(n, (255, 40, 0))),
        (52, _solid(n, (255, 255, 255))),
        (60, _solid(n, (40, 40, 40))),
    ]
    return _show("demo: ring and arrow on a curve", n, 60.0, leader, shapes, lights, _DEMO_SEP)


_DEMO_SEP = 1.0
"""The demo's limits.min_separation (m)."""

_DEMO_LINE_MAX = 20
"""Up to this many drones the demo is one ring and one chevron line (the example show)."""


def _ring_show(n: int) -> dict[str, Any]:
    spacing = 2.5
    radius = geo.ring_radius(n, spacing)
    ground = geo.ring_of(n, radius, 1.25 * spacing, vertical=False)
    ring = geo.ring_of(n, radius, 1.25 * spacing, vertical=True)
    radius = float(np.abs(ring[:, 2]).max())
    alt = radius + 8.0
    # One full turn in 30 s up to the one-circle size; a bigger target turns less, its rim
    # at the speed of a 200-drone ring's (else the whole show stretches to keep it).
    turn: float = (
        360
        if n <= geo.ONE_RING_MAX
        else round(360.0 * geo.ring_radius(geo.ONE_RING_MAX) / radius, 1)
    )
    leader = {
        "interp": "smooth",
        "orientation": "keyframes",
        "keyframes": [
            {"t": 0, "pos": [0, 0, 0], "heading_deg": 0},
            {"t": 12, "pos": [0, 0, alt], "heading_deg": 0},
            {"t": 20, "pos": [0, 0, alt], "heading_deg": 0},
            {"t": 50, "pos": [0, 0, alt], "heading_deg": turn},
            {"t": 58, "pos": [0, 0, alt], "heading_deg": turn},
            {"t": 70, "pos": [0, 0, 0], "heading_deg": turn},
        ],
    }
    back = geo.landing_shape(ground, turn, ring)
    shapes = [(0, ground), (12, ground), (20, ring), (50, ring), (58, back), (70, back)]
    lights = [
        (0, _solid(n, (30, 30, 30))),
        (12, _solid(n, (255, 255, 255))),
        (20, _colors_hsv(n, 0.0, 1.0)),
        (50, _colors_hsv(n, 0.5, 1.0)),
        (58, _solid(n, (255, 255, 255))),
        (70, _solid(n, (30, 30, 30))),
    ]
    return _show("rotating ring", n, 70.0, leader, shapes, lights, 1.5)


def _grid_show(n: int) -> dict[str, Any]:
    spacing = 2.5
    grid = geo.ground_grid(n, spacing)
    w1 = geo.match(grid, geo.word("SKY", n, spacing))
    w2 = geo.match(w1, geo.word("FORM", n, spacing))
    # Back down onto the home grid by the same matching as every other morph: an
    # unmatched return (slot i to its own home) crossed paths in the letters' plane
    # (two drones 1 cm apart at 150). Drones may land on another drone's home.
    back = geo.match(w2, grid)
    h = float(max(w1[:, 2].max() - w1[:, 2].min(), w2[:, 2].max() - w2[:, 2].min()))
    alt = h / 2 + 10.0
    climb = max(15.0, alt / 2.0)
    t1 = climb
    leader = {
        "interp": "smooth",
        "orientation": "keyframes",
        "keyframes": [
            {"t": 0, "pos": [0, 0, 0], "heading_deg": 0},
            {"t": t1, "pos": [0, 0, alt], "heading_deg": 0},
            {"t": t1 + 60, "pos": [0, 0, alt], "heading_deg": 0},
            {"t": t1 + 60 + climb, "pos": [0, 0, 0], "heading_deg": 0},
        ],
    }
    shapes = [
        (0, grid),
        (t1, grid),
        (t1 + 16, w1),
        (t1 + 26, w1),
        (t1 + 38, w2),
        (t1 + 48, w2),
        (t1 + 60, back),
        (t1 + 60 + climb, back),
    ]
    lights = [
        (0, _solid(n, (30, 30, 30))),
        (t1, _solid(n, (255, 255, 255))),
        (t1 + 12, _colors_hsv(n, 0.6, 0.25)),
        (t1 + 24, _colors_hsv(n, 0.6, 0.25)),
        (t1 + 36, _colors_hsv(n, 0.05, 0.15)),
        (t1 + 48, _colors_hsv(n, 0.05, 0.15)),
        (t1 + 60, _solid(n, (255, 255, 255))),
        (t1 + 60 + climb, _solid(n, (30, 30, 30))),
    ]
    return _show("grid to SKY / FORM", n, t1 + 60 + climb, leader, shapes, lights, 1.0)


def _sphere_show(n: int) -> dict[str, Any]:
    spacing = 2.5
    grid = geo.ground_grid(n, spacing)
    radius = max(5.0, spacing * math.sqrt(n / (4 * math.pi)) * 1.3)
    sph = geo.match(grid, geo.sphere(n, radius))
    alt = radius + 10.0
    climb = max(15.0, alt / 2.0)
    leader = {
        "interp": "smooth",
        "orientation": "keyframes",
        "keyframes": [
            {"t": 0, "pos": [0, 0, 0], "heading_deg": 0},
            {"t": climb, "pos": [0, 0, alt], "heading_deg": 0},
            {"t": climb + 40, "pos": [0, 0, alt], "heading_deg": 180},
            {"t": 2 * climb + 40, "pos": [0, 0, 0], "heading_deg": 180},
        ],
    }
    t1 = climb
    back = geo.landing_shape(grid, 180.0, sph)  # the leader's heading at touchdown
    shapes = [
        (0, grid),
        (t1, grid),
        (t1 + 12, sph),
        (t1 + 30, sph),
        (t1 + 40, back),
        (2 * t1 + 40, back),
    ]
    lights = [
        (0, _solid(n, (30, 30, 30))),
        (t1 + 12, _colors_hsv(n, 0.0, 1.0)),
        (t1 + 30, _colors_hsv(n, 0.3, 1.0)),
        (2 * t1 + 40, _solid(n, (30, 30, 30))),
    ]
    return _show("sphere", n, 2 * climb + 40, leader, shapes, lights, 1.5)


HEADROOM = 0.6
"""Generated shows use at most this fraction of each speed / acceleration limit."""


def _fit_to_limits(show: dict[str, Any]) -> dict[str, Any]:
    """Stretch the show's time axis until every planned speed and acceleration has headroom."""
    from shared.show import compile_show, parse_show

    lim = show["limits"]
    reach = top = 0.0
    for _ in range(4):
        cs = compile_show(parse_show(show))
        ts = np.arange(0.0, cs.duration, 0.1)
        ratio = 0.0
        for k in range(0, len(ts), 50):  # max over chunks: small ones stay in cache
            smp = cs.sample(ts[k : k + 50])
            v, a = smp.vel, smp.acc
            reach = max(reach, float(np.abs(smp.pos[..., :2]).max()))
            top = max(top, float(smp.pos[..., 2].max()))
            ratio = max(
                ratio,
                float(np.hypot(v[..., 0], v[..., 1]).max()) / lim["max_speed_xy"],
                float(v[..., 2].max()) / lim["max_speed_up"],
                float(-v[..., 2].min()) / lim["max_speed_down"],
                (float(np.linalg.norm(a, axis=-1).max()) / lim["max_accel"]) ** 0.5,
            )
        stretch = ratio / HEADROOM
        if stretch <= 1.0:
            break
        stretch = round(stretch * 1.02, 3)
        show["duration"] = round(show["duration"] * stretch, 3)
        for part in ("leader", "formations", "lights"):
            for kf in show[part]["keyframes"]:
                kf["t"] = round(kf["t"] * stretch, 3)
    # A large fleet's picture outgrows the default envelope (±150 m, 120 m): the test show
    # declares the envelope it flies in (stretching time moves nobody, so these hold).
    half = float(show["geofence"]["polygon"][2][0])
    if reach + 10.0 > half:
        h = float(math.ceil(reach + 10.0))
        show["geofence"]["polygon"] = [[-h, -h], [-h, h], [h, h], [h, -h]]
    if top + 10.0 > lim["max_altitude"]:
        lim["max_altitude"] = float(math.ceil(top + 10.0))
    return show


def generate(kind: str, n: int) -> dict[str, Any]:
    """A show dict of the given kind and size (validate it with ``parse_show``)."""
    if n < 2 or n > 20_000:
        raise ConfigError("drone count out of range", where="--drones", why="2..20000")
    if kind == "demo":
        return _fit_to_limits(_demo(n))
    if kind == "ring":
        return _fit_to_limits(_ring_show(n))
    if kind == "grid":
        return _fit_to_limits(_grid_show(n))
    if kind == "sphere":
        return _fit_to_limits(_sphere_show(n))
    raise ConfigError(f"unknown show kind {kind!r}", where="KIND", why=f"one of {', '.join(KINDS)}")
