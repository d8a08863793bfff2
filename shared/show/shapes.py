"""Shapes for the show generators (:mod:`shared.show.generate`): formations as (N, 3)
body-frame offsets in metres (x forward, y right, z up), and the slot matching that keeps
synchronous straight-line morphs from crossing."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from shared.frames import F64, ShowAxes

__all__ = [
    "EXACT_MATCH_MAX",
    "ONE_RING_MAX",
    "SLAB",
    "arrow",
    "ground_grid",
    "landing_shape",
    "match",
    "morph_clearance",
    "ring",
    "ring_of",
    "ring_radius",
    "rings",
    "sphere",
    "widen",
    "word",
]

_FONT = {
    "S": ["01111", "10000", "10000", "01110", "00001", "00001", "11110"],
    "K": ["10001", "10010", "10100", "11000", "10100", "10010", "10001"],
    "Y": ["10001", "10001", "01010", "00100", "00100", "00100", "00100"],
    "F": ["11111", "10000", "10000", "11110", "10000", "10000", "10000"],
    "O": ["01110", "10001", "10001", "10001", "10001", "10001", "01110"],
    "R": ["11110", "10001", "10001", "11110", "10100", "10010", "10001"],
    "M": ["10001", "11011", "10101", "10101", "10001", "10001", "10001"],
}


def ground_grid(n: int, spacing: float) -> F64:
    """Homes: a near-square grid on the ground (body forward/right, up = 0), centred."""
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    k = np.arange(n)
    fwd = (k // cols - (rows - 1) / 2) * spacing
    right = (k % cols - (cols - 1) / 2) * spacing
    return np.column_stack((fwd, right, np.zeros(n)))


def word(text: str, n: int, spacing: float) -> F64:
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


def ring(n: int, radius: float, vertical: bool = True) -> F64:
    a = 2 * math.pi * np.arange(n) / n
    if vertical:
        return np.column_stack((np.zeros(n), radius * np.cos(a), radius * np.sin(a)))
    return np.column_stack((radius * np.cos(a), radius * np.sin(a), np.zeros(n)))


ONE_RING_MAX = 200
"""Up to this many drones a ring is one circle; beyond, concentric circles (a target),
so that its size grows as √N and the morphs into it stay short at any fleet size."""


def rings(n: int, gap: float, inner: float, vertical: bool = True) -> F64:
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
    pts = [ring(int(c), float(ri), vertical) for ri, c in zip(rad, counts, strict=True) if c > 0]
    return np.concatenate(pts)


def ring_of(n: int, radius: float, gap: float, vertical: bool = True) -> F64:
    """A circle of ``n`` (radius ``radius``) up to ``ONE_RING_MAX`` drones, else a target."""
    if n <= ONE_RING_MAX:
        return ring(n, radius, vertical)
    return rings(n, gap, 6.0, vertical)


def landing_shape(homes: F64, heading_deg: float, prev: F64) -> F64:
    """Body-frame offsets that put the structure, turned to ``heading_deg``, back on the
    home set ``homes`` (the body offsets at heading 0), slots matched from ``prev``.

    When the turned home set is the home set itself (a full turn, or a grid that looks
    the same after a half turn) every drone lands on its own home: ``homes`` unchanged.
    """
    body = ShowAxes(heading_deg).from_north(homes)  # R(χ)ᵀ · world, χ clockwise from north
    a, b = np.round(homes, 6), np.round(body, 6)
    if np.array_equal(a[np.lexsort(a.T[::-1])], b[np.lexsort(b.T[::-1])]):
        return homes
    return match(prev, body)


def sphere(n: int, radius: float) -> F64:
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    th = math.pi * (1 + 5**0.5) * k
    return radius * np.column_stack(
        (np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi))
    )


EXACT_MATCH_MAX = 2000
"""Up to this many drones the assignment is the exact optimum (``linear_sum_assignment``)."""


SLAB = 500


def match(prev: F64, nxt: F64) -> F64:
    """Reorder ``nxt`` so slot i goes where the squared-distance assignment sends it.

    Exact up to ``EXACT_MATCH_MAX`` drones. Larger fleets (the exact O(N³)
    assignment takes minutes at 5 000) are cut into equal-count slabs along the
    axis both shapes spread over most, in the same order on both sides, and each
    slab pair is matched exactly: paths keep their order along that axis, so
    slabs cannot cross each other.
    """
    n = len(prev)
    if n <= EXACT_MATCH_MAX:
        cost = ((prev[:, None, :] - nxt[None, :, :]) ** 2).sum(-1)
        _, col = linear_sum_assignment(cost)
        out: F64 = nxt[col]
        return out
    axis = int(np.argmax(np.ptp(prev, axis=0) * np.ptp(nxt, axis=0)))
    others = [c for c in range(3) if c != axis]
    ia = np.lexsort([prev[:, c] for c in others[::-1]] + [prev[:, axis]])
    ib = np.lexsort([nxt[:, c] for c in others[::-1]] + [nxt[:, axis]])
    res = np.empty_like(nxt)
    k = max(1, round(n / SLAB))
    for sa, sb in zip(np.array_split(ia, k), np.array_split(ib, k), strict=True):
        cost = ((prev[sa][:, None, :] - nxt[sb][None, :, :]) ** 2).sum(-1)
        _, col = linear_sum_assignment(cost)
        res[sa] = nxt[sb][col]
    return res


def morph_clearance(a: F64, b: F64) -> float:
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


def widen(grid: F64, ring: F64, arrow: F64) -> tuple[F64, F64]:
    """``ring`` and ``arrow`` (N, 3) reassigned, two slots swapped at a time, while a
    swap widens the closest approach of the loop grid → ring → arrow → grid.

    The squared-distance matching minimises travel, not near passes: on the 10-drone
    demo two drones passed 1.03 m apart against a 1.0 m limit, a margin no flown show
    keeps (each drone's RTK fix wanders ~2 cm, its tracking a few cm more); the swaps
    give 1.78 m. O(N²) clearance evaluations per pass, for the demo's up-to-20 drones.
    """

    def worst(r: F64, a: F64) -> float:
        return min(morph_clearance(grid, r), morph_clearance(r, a), morph_clearance(a, grid))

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


def arrow(n: int, spacing: float, line_max: int) -> F64:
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


def ring_radius(n: int, spacing: float = 2.5) -> float:
    return max(6.0, spacing * n / (2 * math.pi) * 1.25)
