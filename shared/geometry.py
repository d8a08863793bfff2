"""Closest approach of two points moving on straight lines over one step (pure numpy).

The one formula every separation check uses between samples: the admission engine over
a planned path, the rehearsals over flown or recorded ones.
"""

from __future__ import annotations

import numpy as np

from shared.frames import F64

__all__ = ["closest_approach"]


def closest_approach(r0: F64, dr: F64, axis: int = -1) -> tuple[F64, F64]:
    """Smallest |r0 + s·dr| over s ∈ [0, 1], and that s.

    ``r0`` is a pair's relative position at the start of a step and ``dr`` its change
    over the step (m; the coordinates along ``axis``, any other shape broadcast): the
    relative motion is straight at constant speed. A pair that does not move (dr = 0)
    is closest at s = 0. Returns (distance m, s), both without ``axis``.
    """
    den = np.sum(dr * dr, axis=axis)
    num = np.sum(r0 * dr, axis=axis)
    s = np.zeros_like(den)
    np.divide(-num, den, out=s, where=den > 0.0)
    np.clip(s, 0.0, 1.0, out=s)
    closest = r0 + np.expand_dims(s, axis) * dr
    dist: F64 = np.sqrt(np.sum(closest * closest, axis=axis))
    return dist, s
