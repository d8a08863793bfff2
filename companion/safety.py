"""Own-state safety checks: predicted geofence and altitude breaches (pure)."""

from __future__ import annotations

import numpy as np

from shared.show.model import Show

__all__ = ["inside_polygon", "predicted_breach"]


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


def predicted_breach(pos: np.ndarray, vel: np.ndarray, horizon_s: float, show: Show) -> str:
    """A reason string when ``pos + vel·horizon`` leaves the fence or the altitude band."""
    p = pos + vel * horizon_s
    if p[2] > show.limits.max_altitude:
        return f"altitude {p[2]:.1f} m predicted above {show.limits.max_altitude:.1f} m"
    if show.geofence is not None:
        poly = [tuple(v) for v in show.geofence.polygon]
        for q in (pos, p):
            if not inside_polygon(float(q[0]), float(q[1]), poly):  # type: ignore[arg-type]
                return f"geofence breach predicted at ({q[0]:.1f}, {q[1]:.1f})"
    return ""
