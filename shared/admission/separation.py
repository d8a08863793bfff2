"""Minimum pairwise separation of airborne drones, one k-d tree per sample.

Drones below the ground height (z up, m) are left out: operators place them
about a metre apart on the ground, closer than any in-flight minimum. For each
sample only the pairs closer than the limit are produced (``query_pairs``),
so the cost is O(N log N) per sample instead of the all-pairs O(N²).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from shared.admission.findings import Finding
from shared.frames import F64

__all__ = ["SeparationCheck", "min_separation_naive"]


@dataclass
class SeparationCheck:
    """Accumulates close pairs over samples; ``finding()`` reports the worst pairs."""

    min_sep: float
    ground_height: float
    max_pairs: int = 10
    count: int = 0
    worst: dict[tuple[int, int], tuple[float, float]] = field(default_factory=dict)
    min_seen: float = float("inf")

    def update(self, ts: F64, pos: F64) -> None:
        """Fold in positions (T, N, 3) at times ts (T,), local frame, m."""
        for k in range(pos.shape[0]):
            p = pos[k]
            idx = np.flatnonzero(p[:, 2] >= self.ground_height)
            if idx.size < 2:
                continue
            q = p[idx]
            pairs = cKDTree(q).query_pairs(self.min_sep, output_type="ndarray")
            if not len(pairs):
                continue
            d = np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=1)
            self.count += len(pairs)
            t = float(ts[k])
            order = np.argsort(d)[: self.max_pairs]
            for j in order:
                a, b = int(idx[pairs[j, 0]]) + 1, int(idx[pairs[j, 1]]) + 1
                key = (min(a, b), max(a, b))
                dj = float(d[j])
                if key not in self.worst or dj < self.worst[key][0]:
                    self.worst[key] = (dj, t)
            self.min_seen = min(self.min_seen, float(d[order[0]]))
            if len(self.worst) > 4 * self.max_pairs:
                keep = sorted(self.worst.items(), key=lambda kv: kv[1][0])[: self.max_pairs]
                self.worst = dict(keep)

    def finding(self) -> Finding | None:
        if not self.count:
            return None
        top = sorted(self.worst.items(), key=lambda kv: kv[1][0])[: self.max_pairs]
        (a, b), (d, t) = top[0]
        listed = ", ".join(f"{i}–{j} {dd:.2f} m at {tt:.1f} s" for (i, j), (dd, tt) in top)
        drones = sorted({s for (i, j), _ in top for s in (i, j)})
        return Finding(
            severity="error",
            rule="separation.min_distance",
            message=(
                f"drones {a} and {b} come {d:.2f} m apart at t = {t:.2f} s, below "
                f"limits.min_separation = {self.min_sep:.3g} m ({self.count} close pair-samples;"
                f" worst pairs: {listed})"
            ),
            drones=drones,
            t=round(t, 3),
            value=round(d, 4),
            limit=self.min_sep,
            count=self.count,
        )


def min_separation_naive(pos: F64, ground_height: float) -> float:
    """Reference all-pairs minimum distance (m) over positions (T, N, 3): O(T·N²)."""
    best = float("inf")
    for k in range(pos.shape[0]):
        p = pos[k][pos[k][:, 2] >= ground_height]
        if len(p) < 2:
            continue
        d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
        np.fill_diagonal(d2, np.inf)
        best = min(best, float(np.sqrt(d2.min())))
    return best
