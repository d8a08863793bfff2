"""Own-state safety checks: predicted geofence and altitude breaches (pure)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.admission.geofence import is_convex, signed_distance
from shared.show.model import Show

__all__ = ["Fence", "fence_polygon", "predicted_breach"]


@dataclass(frozen=True)
class Fence:
    """A show's geofence: vertices (E, 2) in the local frame [m], and whether it is convex
    (:func:`~shared.admission.geofence.is_convex`, decided once, not each tick)."""

    polygon: np.ndarray
    convex: bool


def fence_polygon(show: Show) -> Fence | None:
    """The show's geofence, or None without a fence."""
    if show.geofence is None:
        return None
    poly = np.array([(float(v[0]), float(v[1])) for v in show.geofence.polygon])
    return Fence(poly, is_convex(poly))


def predicted_breach(
    pos: np.ndarray,
    vel: np.ndarray,
    horizon_s: float,
    show: Show,
    fence: Fence | None = None,
) -> str:
    """A reason string when ``pos + vel·horizon`` leaves the fence or the altitude band.

    ``pos`` [m] and ``vel`` [m/s] (3,), local frame; ``horizon_s`` [s]. ``fence``: the
    show's :func:`fence_polygon`, when the caller keeps it (a control loop calls this
    every tick)."""
    x, y, z = (float(c) for c in pos)
    vx, vy, vz = (float(c) for c in vel)
    p = (x + vx * horizon_s, y + vy * horizon_s, z + vz * horizon_s)
    if p[2] > show.limits.max_altitude:
        return f"altitude {p[2]:.1f} m predicted above {show.limits.max_altitude:.1f} m"
    f = fence if fence is not None else fence_polygon(show)
    if f is not None:
        pts = np.array(((x, y), (p[0], p[1])))
        d = signed_distance(pts, f.polygon, convex=f.convex)
        for q, dq in zip(pts.tolist(), d.tolist(), strict=True):
            if dq < 0.0:
                return f"geofence breach predicted at ({q[0]:.1f}, {q[1]:.1f})"
    return ""
