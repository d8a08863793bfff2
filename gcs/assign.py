"""Slot ↔ vehicle assignment: explicit maps checked, automatic by minimum total distance."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from shared.errors import Refusal
from shared.frames import F64, Vec3

__all__ = ["MAX_DISTANCE_M", "auto_assign", "check_explicit"]


MAX_DISTANCE_M = 1e8
"""Farthest a vehicle may be from a home (m) for the automatic assignment: 100 000 km,
more than any two places on Earth are apart, so a farther position is no real place."""


def _unusable(homes: F64, pos: F64) -> list[str]:
    """Why each vehicle (rows of ``pos``) cannot be placed: "" when it can."""
    out = []
    for p in pos:
        if not np.isfinite(p[:2]).all():
            out.append(f"position ({p[0]:g}, {p[1]:g}) is not finite")
            continue
        far = float(np.hypot(*(homes[:, :2] - p[:2]).T).max())  # hypot: no overflow
        if not far <= MAX_DISTANCE_M:
            out.append(
                f"position ({p[0]:.3g}, {p[1]:.3g}) m is {far:.3g} m from a home, "
                f"farther than any place on Earth ({MAX_DISTANCE_M:.0e} m)"
            )
            continue
        out.append("")
    return out


def auto_assign(homes: F64, vehicles: dict[int, Vec3]) -> dict[int, int]:
    """Slot (1..N) → sysid minimising the summed horizontal distance vehicle → home.

    ``homes`` (N, 3) and the vehicles' positions in the show's frame (m). Vehicles whose
    position is not finite or farther than :data:`MAX_DISTANCE_M` from a home are left
    out. Needs at least N vehicles with a usable position; raises
    :class:`~shared.errors.Refusal` naming the vehicles left out, and why, otherwise.
    """
    n = homes.shape[0]
    if len(vehicles) < n:
        raise Refusal(f"{n} slots but only {len(vehicles)} vehicles report a position")
    sysids = sorted(vehicles)
    pos = np.array([vehicles[s] for s in sysids], dtype=np.float64).reshape(-1, 3)
    why = _unusable(homes, pos)
    ok = [i for i, w in enumerate(why) if not w]
    if len(ok) < n:
        bad = "; ".join(f"sysid {sysids[i]}: {w}" for i, w in enumerate(why) if w)
        raise Refusal(
            f"{n} slots but only {len(ok)} of {len(sysids)} vehicles report a usable "
            f"position ({bad})"
        )
    sysids = [sysids[i] for i in ok]
    pos = pos[ok]
    cost = np.hypot(*(homes[:, None, :2] - pos[None, :, :2]).transpose(2, 0, 1))
    rows, cols = linear_sum_assignment(cost)
    return {int(r) + 1: sysids[int(c)] for r, c in zip(rows, cols, strict=True)}


def check_explicit(n: int, mapping: dict[int, int]) -> list[str]:
    """Problems with an explicit slot → sysid map for an N-drone show (empty when fine)."""
    problems = []
    missing = sorted(set(range(1, n + 1)) - set(mapping))
    extra = sorted(set(mapping) - set(range(1, n + 1)))
    if missing:
        problems.append(f"assignment: slots {missing} have no vehicle")
    if extra:
        problems.append(f"assignment: slots {extra} are not in 1..{n}")
    seen: dict[int, int] = {}
    for slot, sysid in sorted(mapping.items()):
        if not 1 <= sysid <= 65535:
            problems.append(f"assignment.{slot}: sysid {sysid} not in 1..65535")
        if sysid in seen:
            problems.append(f"assignment.{slot}: sysid {sysid} already flies slot {seen[sysid]}")
        seen[sysid] = slot
    return problems
