"""Own-state safety checks: predicted geofence and altitude breaches (pure)."""

from __future__ import annotations

import numpy as np

from shared.show.model import Show

__all__ = ["fence_polygon", "inside_polygon", "predicted_breach"]


def inside_polygon(x: float, y: float, poly: list[tuple[float, float]]) -> bool:
    """Even-odd rule point-in-polygon, (x, y) in the local frame [m]."""
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def fence_polygon(show: Show) -> list[tuple[float, float]] | None:
    """The show's geofence as (x, y) vertices [m], or None without a fence."""
    if show.geofence is None:
        return None
    return [(float(v[0]), float(v[1])) for v in show.geofence.polygon]


def predicted_breach(
    pos: np.ndarray,
    vel: np.ndarray,
    horizon_s: float,
    show: Show,
    fence: list[tuple[float, float]] | None = None,
) -> str:
    """A reason string when ``pos + vel·horizon`` leaves the fence or the altitude band.

    ``fence``: the show's :func:`fence_polygon`, when the caller keeps it (a control
    loop calls this every tick)."""
    x, y, z = (float(c) for c in pos)
    vx, vy, vz = (float(c) for c in vel)
    p = (x + vx * horizon_s, y + vy * horizon_s, z + vz * horizon_s)
    if p[2] > show.limits.max_altitude:
        return f"altitude {p[2]:.1f} m predicted above {show.limits.max_altitude:.1f} m"
    poly = fence if fence is not None else fence_polygon(show)
    if poly is not None:
        for q in ((x, y), p):
            if not inside_polygon(q[0], q[1], poly):
                return f"geofence breach predicted at ({q[0]:.1f}, {q[1]:.1f})"
    return ""
