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
from scipy.optimize import linear_sum_assignment

from shared.errors import ConfigError
from shared.frames import F64, ShowAxes

__all__ = ["KINDS", "generate"]

KINDS = ("demo", "ring", "grid", "sphere")

_FONT = {
    "S": ["01111", "10000", "10000", "01110", "00001", "00001", "11110"],
    "K": ["10001", "10010", "10100", "11000", "10100", "10010", "10001"],
    "Y": ["10001", "10001", "01010", "00100", "00100", "00100", "00100"],
    "F": ["11111", "10000", "10000", "11110", "10000", "10000", "10000"],
    "O": ["01110", "10001", "10001", "10001", "10001", "10001", "01110"],
    "R": ["11110", "10001", "10001", "11110", "10100", "10010", "10001"],
    "M": ["10001", "11011", "10101", "10101", "10001", "10001", "10001"],
}


def _ground_grid(n: int, spacing: float) -> F64:
    """Homes: a near-square grid on the ground (body forward/right, up = 0), centred."""
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    k = np.arange(n)
    fwd = (k // cols - (rows - 1) / 2) * spacing
    right = (k % cols - (cols - 1) / 2) * spacing
    return np.column_stack((fwd, right, np.zeros(n)))


def _word(text: str, n: int, spacing: float) -> F64:
    """n points on the word's bitmap in the vertical (right, up) plane, ≥ spacing apart."""
    for f in range(1, 40):
        pts = []
        for li, ch in enumerate(text):
            rows = _FONT[ch]
            for r, row in enumerate(rows):
                for c, bit in enumerate(row):
                    if bit == "1":
                        for a in range(f):
                            for b in range(f):
                                pts.append(((li * 6 + c) * f + a, (6 - r) * f + b))
        if len(pts) >= n:
            break
    p = np.array(sorted(pts), dtype=float)
    pick = p[np.round(np.linspace(0, len(p) - 1, n)).astype(int)] * spacing
    pick -= pick.mean(axis=0)
    return np.column_stack((np.zeros(n), pick[:, 0], pick[:, 1]))


def _ring(n: int, radius: float, vertical: bool = True) -> F64:
    a = 2 * math.pi * np.arange(n) / n
    if vertical:
        return np.column_stack((np.zeros(n), radius * np.cos(a), radius * np.sin(a)))
    return np.column_stack((radius * np.cos(a), radius * np.sin(a), np.zeros(n)))


_ONE_RING_MAX = 200
"""Up to this many drones a ring is one circle; beyond, concentric circles (a target),
so that its size grows as √N and the morphs into it stay short at any fleet size."""


def _rings(n: int, gap: float, inner: float, vertical: bool = True) -> F64:
    """``n`` points on concentric circles ``gap`` apart from radius ``inner`` outwards,
    each circle filled evenly at an arc spacing of about ``gap`` (share ∝ circumference)."""
    radii: list[float] = []
    cap = 0
    r = inner
    while cap < n:
        radii.append(r)
        cap += max(1, int(2 * math.pi * r / gap))
        r += gap
    rad = np.asarray(radii)
    counts = np.floor(n * rad / rad.sum()).astype(int)
    counts[np.argsort(-rad)[: n - int(counts.sum())]] += 1  # the remainder to the outermost
    pts = [_ring(int(c), float(ri), vertical) for ri, c in zip(rad, counts, strict=True) if c > 0]
    return np.concatenate(pts)


def _ring_of(n: int, radius: float, gap: float, vertical: bool = True) -> F64:
    """A circle of ``n`` (radius ``radius``) up to ``_ONE_RING_MAX`` drones, else a target."""
    if n <= _ONE_RING_MAX:
        return _ring(n, radius, vertical)
    return _rings(n, gap, 6.0, vertical)


def _landing_shape(homes: F64, heading_deg: float, prev: F64) -> F64:
    """Body-frame offsets that put the structure, turned to ``heading_deg``, back on the
    home set ``homes`` (the body offsets at heading 0), slots matched from ``prev``.

    When the turned home set is the home set itself (a full turn, or a grid that looks
    the same after a half turn) every drone lands on its own home: ``homes`` unchanged.
    """
    body = ShowAxes(heading_deg).from_north(homes)  # R(χ)ᵀ · world, χ clockwise from north
    a, b = np.round(homes, 6), np.round(body, 6)
    if np.array_equal(a[np.lexsort(a.T[::-1])], b[np.lexsort(b.T[::-1])]):
        return homes
    return _match(prev, body)


def _sphere(n: int, radius: float) -> F64:
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    th = math.pi * (1 + 5**0.5) * k
    return radius * np.column_stack(
        (np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi))
    )


_EXACT_MATCH_MAX = 2000
"""Up to this many drones the assignment is the exact optimum (``linear_sum_assignment``)."""

_SLAB = 500


def _match(prev: F64, nxt: F64) -> F64:
    """Reorder ``nxt`` so slot i goes where the squared-distance assignment sends it.

    Exact up to ``_EXACT_MATCH_MAX`` drones. Larger fleets (the exact O(N³)
    assignment takes minutes at 5 000) are cut into equal-count slabs along the
    axis both shapes spread over most, in the same order on both sides, and each
    slab pair is matched exactly: paths keep their order along that axis, so
    slabs cannot cross each other.
    """
    n = len(prev)
    if n <= _EXACT_MATCH_MAX:
        cost = ((prev[:, None, :] - nxt[None, :, :]) ** 2).sum(-1)
        _, col = linear_sum_assignment(cost)
        out: F64 = nxt[col]
        return out
    axis = int(np.argmax(np.ptp(prev, axis=0) * np.ptp(nxt, axis=0)))
    others = [c for c in range(3) if c != axis]
    ia = np.lexsort([prev[:, c] for c in others[::-1]] + [prev[:, axis]])
    ib = np.lexsort([nxt[:, c] for c in others[::-1]] + [nxt[:, axis]])
    res = np.empty_like(nxt)
    k = max(1, round(n / _SLAB))
    for sa, sb in zip(np.array_split(ia, k), np.array_split(ib, k), strict=True):
        cost = ((prev[sa][:, None, :] - nxt[sb][None, :, :]) ** 2).sum(-1)
        _, col = linear_sum_assignment(cost)
        res[sa] = nxt[sb][col]
    return res


def _morph_clearance(a: F64, b: F64) -> float:
    """The least distance (m) between any two drones while the structure morphs from
    ``a`` to ``b`` (N, 3), every drone along its straight line with the same timing, as
    the show's smooth interpolation moves them at a fixed heading.

    A pair's separation is d(s) = Δa + s·(Δb − Δa), s ∈ [0, 1]; its minimum is at the
    projection s* = −Δa·(Δb − Δa)/|Δb − Δa|², clipped to [0, 1].
    """
    i, j = np.triu_indices(len(a), 1)
    da = a[i] - a[j]
    dd = (b[i] - b[j]) - da
    den = np.einsum("ij,ij->i", dd, dd)
    s = np.clip(-np.einsum("ij,ij->i", da, dd) / np.maximum(den, 1e-12), 0.0, 1.0)
    closest = da + s[:, None] * dd
    return float(np.sqrt(np.einsum("ij,ij->i", closest, closest).min(initial=math.inf)))


def _widen(grid: F64, ring: F64, arrow: F64) -> tuple[F64, F64]:
    """``ring`` and ``arrow`` (N, 3) reassigned, two slots swapped at a time, while a
    swap widens the closest approach of the loop grid → ring → arrow → grid.

    The squared-distance matching minimises travel, not near passes: on the 10-drone
    demo two drones passed 1.03 m apart against a 1.0 m limit, a margin no flown show
    keeps (each drone's RTK fix wanders ~2 cm, its tracking a few cm more); the swaps
    give 1.78 m. O(N²) clearance evaluations per pass, for the demo's up-to-20 drones.
    """

    def worst(r: F64, a: F64) -> float:
        return min(_morph_clearance(grid, r), _morph_clearance(r, a), _morph_clearance(a, grid))

    best = worst(ring, arrow)
    pairs = list(zip(*np.triu_indices(len(grid), 1), strict=True))
    improved = True
    while improved:
        improved = False
        for which in (0, 1):
            for i, j in pairs:
                r, a = ring.copy(), arrow.copy()
                shape = r if which == 0 else a
                shape[[i, j]] = shape[[j, i]]
                w = worst(r, a)
                if w > best + 1e-9:
                    ring, arrow, best, improved = r, a, w, True
    return ring, arrow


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
    grid = _ground_grid(n, spacing)
    if n <= _DEMO_LINE_MAX:
        ring = _match(grid, _ring(n, max(4.0, 1.2 * spacing * n / (2 * math.pi))))
        arrow = _match(ring, _arrow(n, spacing, _DEMO_LINE_MAX))
        ring, arrow = _widen(grid, ring, arrow)
        # Each drone home to its own spot where that way crosses nobody (2, 3, 5, 6, 9, 10,
        # 11, 14, 19 drones: the example show's 10 among them); else the matched way home,
        # as beyond 20 (at 4 drones two of them met head-on, from 12 the chevron's ends
        # crossed the grid's middle rows 0.7 m apart).
        back = grid if _morph_clearance(arrow, grid) >= _DEMO_SEP else _match(arrow, grid)
    else:  # a target and nested chevrons, ≈ √N across, and a matched way home
        ring = _match(grid, _rings(n, 1.2 * spacing, 4.0))
        arrow = _match(ring, _arrow(n, spacing, 0))
        back = _match(arrow, grid)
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


def _arrow(n: int, spacing: float, line_max: int) -> F64:
    """A chevron pointing up in the vertical (right, up) plane: one line of ``n`` up to
    ``line_max`` drones, else nested chevrons 1.5·``spacing`` apart, ≈ √N wide."""
    # m drones a row spread over ≈ 2.3·m m; rows 1.5·spacing apart: m ≈ 1.65 rows is square.
    rows = 1 if n <= line_max else math.ceil(math.sqrt(n / 1.65))
    counts = [n // rows + (1 if i < n % rows else 0) for i in range(rows)]
    pts = []
    for i, m in enumerate(counts):
        half = max(6.0, spacing * m / 2.2) if rows == 1 else spacing * m / 2.2
        r = np.linspace(-1, 1, m) * half
        pts.append(np.column_stack((np.zeros(m), r, -0.6 * np.abs(r) + 2.0 - i * 1.5 * spacing)))
    out = np.concatenate(pts)
    if rows > 1:
        out[:, 2] -= out[:, 2].mean()
    return out


def _ring_radius(n: int, spacing: float = 2.5) -> float:
    return max(6.0, spacing * n / (2 * math.pi) * 1.25)


def _ring_show(n: int) -> dict[str, Any]:
    spacing = 2.5
    radius = _ring_radius(n, spacing)
    ground = _ring_of(n, radius, 1.25 * spacing, vertical=False)
    ring = _ring_of(n, radius, 1.25 * spacing, vertical=True)
    radius = float(np.abs(ring[:, 2]).max())
    alt = radius + 8.0
    # One full turn in 30 s up to the one-circle size; a bigger target turns less, its rim
    # at the speed of a 200-drone ring's (else the whole show stretches to keep it).
    turn: float = (
        360 if n <= _ONE_RING_MAX else round(360.0 * _ring_radius(_ONE_RING_MAX) / radius, 1)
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
    back = _landing_shape(ground, turn, ring)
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
    grid = _ground_grid(n, spacing)
    w1 = _match(grid, _word("SKY", n, spacing))
    w2 = _match(w1, _word("FORM", n, spacing))
    # Back down onto the home grid by the same matching as every other morph: an
    # unmatched return (slot i to its own home) crossed paths in the letters' plane
    # (two drones 1 cm apart at 150). Drones may land on another drone's home.
    back = _match(w2, grid)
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
    grid = _ground_grid(n, spacing)
    radius = max(5.0, spacing * math.sqrt(n / (4 * math.pi)) * 1.3)
    sph = _match(grid, _sphere(n, radius))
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
    back = _landing_shape(grid, 180.0, sph)  # the leader's heading at touchdown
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
