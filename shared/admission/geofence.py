"""Signed distance of points to a simple polygon (positive inside), vectorised.

Both variants loop over the fence's edges (a handful) and keep one running
array the size of the points, so memory and time stay linear in the points and
nothing (points × edges) is ever formed.
"""

from __future__ import annotations

import numpy as np

from shared.frames import F64

__all__ = ["is_convex", "signed_distance"]


def is_convex(polygon: F64) -> bool:
    """True for a convex polygon (either winding), vertices (E, 2)."""
    d = np.roll(polygon, -1, axis=0) - polygon
    cross = d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0]
    nz = cross[np.abs(cross) > 1e-12]
    return bool(nz.size and (np.all(nz > 0) or np.all(nz < 0)))


def _convex(px: F64, py: F64, polygon: F64) -> F64:
    """Min signed distance to the edge lines: exact inside, a lower bound of the gap outside."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    area2 = float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))
    sign = 1.0 if area2 > 0 else -1.0  # CCW: interior is left of each edge
    out: F64 | None = None
    for (ax, ay), (bx, by) in zip(a.tolist(), b.tolist(), strict=True):
        ex, ey = bx - ax, by - ay
        ln = float(np.hypot(ex, ey))
        if ln <= 0.0:
            continue  # repeated vertex: no edge
        nx, ny = -ey * sign / ln, ex * sign / ln
        d = px * nx + py * ny
        d -= nx * ax + ny * ay
        out = d if out is None else np.minimum(out, d, out=out)
    assert out is not None  # a convex polygon has edges
    return out


def _general(px: F64, py: F64, polygon: F64) -> F64:
    """Even-odd inside test and exact distance to the nearest edge segment."""
    inside = np.zeros(px.shape, dtype=bool)
    dist2: F64 = np.full(px.shape, np.inf)
    b = np.roll(polygon, -1, axis=0)
    for (ax, ay), (bx, by) in zip(polygon.tolist(), b.tolist(), strict=True):
        ex, ey = bx - ax, by - ay
        rx, ry = px - ax, py - ay
        if ay != by:  # a horizontal edge never straddles the ray
            straddle = (ay > py) != (by > py)
            inside ^= straddle & (px < ax + ry * ex / ey)
        len2 = max(ex * ex + ey * ey, 1e-12)
        u = np.clip((rx * ex + ry * ey) / len2, 0.0, 1.0)
        dx, dy = px - (ax + u * ex), py - (ay + u * ey)
        np.minimum(dist2, dx * dx + dy * dy, out=dist2)
    dist = np.sqrt(dist2)
    out: F64 = np.where(inside, dist, -dist)
    return out


def signed_distance(points: F64, polygon: F64, *, convex: bool | None = None) -> F64:
    """Distance (m) of ``points`` (..., 2) to the edge of ``polygon`` (E, 2); < 0 outside.

    Both in the local frame (x north, y east). Convex fences use the edge
    half-planes (outside, the value is a lower bound of the gap); others the
    even-odd crossing rule and the exact distance to each edge segment.
    ``convex``: the result of :func:`is_convex` when the caller already has it.
    """
    px = np.ascontiguousarray(points[..., 0], dtype=np.float64)
    py = np.ascontiguousarray(points[..., 1], dtype=np.float64)
    poly = np.asarray(polygon, dtype=np.float64)
    if convex is None:
        convex = is_convex(poly)
    return _convex(px, py, poly) if convex else _general(px, py, poly)
