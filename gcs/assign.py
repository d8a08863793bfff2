"""Slot ↔ vehicle assignment: explicit maps checked, automatic by minimum total distance."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from shared.frames import F64

__all__ = ["auto_assign", "check_explicit"]


def auto_assign(homes: F64, vehicles: dict[int, tuple[float, float, float]]) -> dict[int, int]:
    """Slot (1..N) → sysid minimising the summed horizontal distance vehicle → home.

    Needs at least N vehicles with a position; raises ValueError otherwise.
    """
    n = homes.shape[0]
    if len(vehicles) < n:
        raise ValueError(f"{n} slots but only {len(vehicles)} vehicles report a position")
    sysids = sorted(vehicles)
    pos = np.array([vehicles[s] for s in sysids], dtype=np.float64)
    cost = np.linalg.norm(homes[:, None, :2] - pos[None, :, :2], axis=2)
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
