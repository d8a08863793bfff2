"""Discrete "1-cosine" gusts (MIL-F-8785C §3.7.5 shape), as a seeded train over the show.

Each gust is the full 1-cosine wave of amplitude A (m/s) and length T (s)::

    v(τ) = A/2 · (1 − cos(2π τ / T))   for 0 ≤ τ ≤ T,   0 otherwise

(the standard's half-wave ramp ``(V_m/2)(1 − cos(π x/d_m))`` up to its peak at
d_m = T/2, then back down the same way). It blows horizontally along the mean
wind and its front travels downwind at the mean wind speed (floored at 3 m/s),
so a drone at position p meets it ``(p·d)/speed`` seconds after a drone at the
origin. Start times are seeded: the first in 5..25 s, then every 10..30 s.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass, field

import numpy as np

from shared.frames import F64

__all__ = ["GustTrain", "one_minus_cosine"]


def one_minus_cosine(tau: F64, amp: float, length: float) -> F64:
    """Gust speed (m/s) τ seconds after its front arrived (zero outside [0, length])."""
    inside = (tau >= 0.0) & (tau <= length)
    out: F64 = np.where(inside, 0.5 * amp * (1.0 - np.cos(2 * math.pi * tau / length)), 0.0)
    return out


@dataclass
class GustTrain:
    """Seeded 1-cosine gusts: ``velocity(t, pos)`` (N, 3) m/s in the local frame."""

    amp: float
    length: float
    downwind: F64  # (3,) unit, horizontal
    front_speed: float
    starts: F64  # (G,) s, arrival of each front at the origin
    _sorted: list[float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._sorted = sorted(float(s) for s in self.starts)

    @staticmethod
    def seeded(
        amp: float,
        length: float,
        downwind: F64,
        mean_speed: float,
        rng: np.random.Generator,
        horizon_s: float = 7200.0,
    ) -> GustTrain:
        gaps = rng.uniform(10.0, 30.0, int(horizon_s / 10.0) + 1)
        starts = rng.uniform(5.0, 25.0) + np.concatenate(([0.0], np.cumsum(gaps)))
        return GustTrain(amp, length, downwind, max(mean_speed, 3.0), starts[starts < horizon_s])

    def velocity(self, t: float, pos: F64) -> F64:
        out = np.zeros(pos.shape)
        self.add_to(out, t, pos)
        return out

    def add_to(self, out: F64, t: float, pos: F64) -> None:
        """Add the gusts at time t to ``out`` (N, 3) m/s (nothing while none is passing)."""
        starts = self._sorted
        d = self.downwind * (1.0 / self.front_speed)
        delay = pos[:, 0] * d[0]  # (N,) s
        delay += pos[:, 1] * d[1]
        if d[2] != 0.0:
            delay += pos[:, 2] * d[2]
        lo, hi = t - self.length - float(delay.max()), t - float(delay.min())
        i0, i1 = bisect_left(starts, lo), bisect_right(starts, hi)
        if i0 >= i1:
            return
        speed = np.zeros(pos.shape[0])
        for s in starts[i0:i1]:  # a gust or two at a time, never a loop over drones
            speed += one_minus_cosine(t - s - delay, self.amp, self.length)
        for j in range(3):
            if self.downwind[j] != 0.0:
                out[:, j] += speed * self.downwind[j]
