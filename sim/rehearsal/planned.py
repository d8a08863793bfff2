"""The planned separation: the closest pair of drones the show itself asks for, scanned
once per show and shared by every controller of a comparison."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.admission.kinematics import keyframe_times
from shared.show.evaluate import CompiledShow
from sim.rehearsal.metrics import SeparationTracker

__all__ = [
    "AIRBORNE_Z",
    "PlannedSeparation",
    "block_steps",
    "footprint",
    "planned_separation",
    "planned_step",
]

AIRBORNE_Z = 0.5
"""Drones at or below this altitude (m) count as on the ground: a pair of two of them is
left out of the separation (they stand about a metre apart on their pads)."""


@dataclass(frozen=True)
class PlannedSeparation:
    """Smallest planned distance (m) between two drones not both on the ground, the pair
    (rows) and when (s)."""

    distance: float
    i: int
    j: int
    t: float


def block_steps(n: int) -> int:
    """Steps per show-evaluation block: big enough to amortise, small enough for memory."""
    return int(max(1, min(64, 200_000 // max(n, 1))))


def planned_step(cs: CompiledShow) -> float:
    """Scan step (s) of the plan: at most min_separation / (2 × the largest relative speed
    the limits allow), and 0.1 s."""
    lim = cs.show.limits
    v = math.hypot(lim.max_speed_xy, max(lim.max_speed_up, lim.max_speed_down))
    return min(0.1, lim.min_separation / (4.0 * v)) if v > 0 else 0.1


def planned_separation(cs: CompiledShow, hz: float | None = None) -> PlannedSeparation:
    """Scan the plan for its closest pair of drones not both on the ground.

    Samples every :func:`planned_step` (or 1/``hz``) s plus every keyframe time (the
    path's corners and min-jerk peaks, as admission samples them), and between two
    samples takes the closest approach along the straight segments joining them. A
    sample whose ground set and relative geometry (positions less the first drone's,
    to 1 nm) equal the previous computed sample's has the same pair distances all the
    way: a rigid formation translating (a climb, a transit) costs no neighbour search.
    """
    best = PlannedSeparation(math.inf, -1, -1, 0.0)
    step = planned_step(cs) if hz is None else 1.0 / hz
    grid = np.arange(0.0, cs.duration + 1e-9, step)
    ts = np.union1d(grid, keyframe_times(cs))
    ts = ts[(ts >= 0.0) & (ts <= cs.duration + 1e-9)]
    b = block_steps(cs.n)
    sep = SeparationTracker()
    prev_rel: np.ndarray | None = None
    prev_mask: np.ndarray | None = None
    t_last = 0.0
    for k0 in range(0, ts.size, b):
        pos = cs.sample(ts[k0 : k0 + b]).pos
        rel_all = pos - pos[:, :1, :]
        for m in range(pos.shape[0]):
            p, rel, t = pos[m], rel_all[m], float(ts[k0 + m])
            mask = p[:, 2] > AIRBORNE_Z
            if (
                prev_rel is not None
                and prev_mask is not None
                and np.array_equal(mask, prev_mask)
                and float(np.abs(rel - prev_rel).max(initial=0.0)) <= 1e-9
            ):
                t_last = t
                continue  # the same geometry: the same pair distances, seen already
            prev_rel, prev_mask = rel, mask
            # the sweep runs from the last computed sample; a skipped stretch since then
            # only translated the fleet, so the pair distances run from those at t_last.
            d, i, j, s = sep.sweep(p, mask)
            if d < best.distance:
                best = PlannedSeparation(d, i, j, t_last + s * (t - t_last))
            t_last = t
    return best


def footprint(
    cs: CompiledShow,
) -> tuple[tuple[float, float], tuple[float, float], float]:
    """Horizontal box (m) the show's drones visit and their highest altitude (m),
    sampled every ~2 s."""
    ts = np.linspace(0.0, cs.duration, max(2, int(cs.duration / 2.0)))
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    z_max = 0.0
    b = block_steps(cs.n)
    for k0 in range(0, ts.size, b):
        pos = cs.sample(ts[k0 : k0 + b]).pos
        p = pos[..., :2].reshape(-1, 2)
        lo, hi = np.minimum(lo, p.min(axis=0)), np.maximum(hi, p.max(axis=0))
        z_max = max(z_max, float(pos[..., 2].max()))
    return (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])), z_max
