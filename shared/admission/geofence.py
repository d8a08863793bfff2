"""Signed distance of points to a simple polygon (positive inside), vectorised."""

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


def _convex(p: F64, polygon: F64) -> F64:
    """Min signed distance to the edge lines: exact inside, a lower bound of the gap outside."""
    a = polygon
    e = np.roll(polygon, -1, axis=0) - a
    area2 = float(
        np.sum(a[:, 0] * np.roll(a, -1, axis=0)[:, 1] - np.roll(a, -1, axis=0)[:, 0] * a[:, 1])
    )
    sign = 1.0 if area2 > 0 else -1.0  # CCW: interior is left of each edge
    nrm = np.column_stack((-e[:, 1], e[:, 0])) * sign / np.linalg.norm(e, axis=1)[:, None]
    off = np.einsum("ij,ij->i", nrm, a)
    d: F64 = (p @ nrm.T - off).min(axis=1)
    return d


def _general(p: F64, polygon: F64) -> F64:
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    px, py = p[:, 0:1], p[:, 1:2]
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    straddle = (ay > py) != (by > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xcross = ax + (py - ay) * (bx - ax) / (by - ay)
    inside = (np.count_nonzero(straddle & (px < xcross), axis=1) % 2) == 1
    ex, ey = bx - ax, by - ay
    len2 = np.maximum(ex * ex + ey * ey, 1e-12)
    u = np.clip(((px - ax) * ex + (py - ay) * ey) / len2, 0.0, 1.0)
    dx, dy = px - (ax + u * ex), py - (ay + u * ey)
    dist = np.sqrt(dx * dx + dy * dy).min(axis=1)
    out: F64 = np.where(inside, dist, -dist)
    return out


def signed_distance(points: F64, polygon: F64) -> F64:
    """Distance (m) of ``points`` (..., 2) to the edge of ``polygon`` (E, 2); < 0 outside.

    Both in the local frame (x north, y east). Convex fences use the edge
    half-planes (outside, the value is a lower bound of the gap); others the
    even-odd crossing rule and the exact distance to each edge segment.
    """
    p = points.reshape(-1, 2)
    d = _convex(p, polygon) if is_convex(polygon) else _general(p, polygon)
    out: F64 = d.reshape(points.shape[:-1])
    return out
