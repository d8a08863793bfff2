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

    def update(self, ts: F64, pos: F64, speed: float = 0.0, stride: int = 5) -> None:
        """Fold in positions (T, N, 3) at times ts (T,), local frame, m.

        One tree per window of ``stride`` samples, queried at the window's middle
        sample with the radius grown by how far two drones can close in half a
        window (2 · ``speed`` (m/s, the fastest drone) · half-window); the exact
        distances of those candidate pairs are then taken at every sample.
        """
        for w0 in range(0, pos.shape[0], stride):
            win = pos[w0 : w0 + stride]
            tw = ts[w0 : w0 + stride]
            mid = len(win) // 2
            half = float(max(tw[-1] - tw[mid], tw[mid] - tw[0]))
            p = win[mid]
            airborne = (win[..., 2] >= self.ground_height).any(axis=0)
            idx = np.flatnonzero(airborne)
            if idx.size < 2:
                continue
            r = self.min_sep + 2.0 * speed * half
            cand = cKDTree(p[idx]).query_pairs(r, output_type="ndarray")
            if not len(cand):
                continue
            a, b = idx[cand[:, 0]], idx[cand[:, 1]]
            d = np.linalg.norm(win[:, a] - win[:, b], axis=-1)  # (W, P)
            up = (win[:, a, 2] >= self.ground_height) & (win[:, b, 2] >= self.ground_height)
            close = (d < self.min_sep) & up
            if not close.any():
                continue
            self.count += int(close.sum())
            dm = np.where(close, d, np.inf)
            best_k = np.argmin(dm, axis=0)
            best = dm[best_k, np.arange(dm.shape[1])]
            hit = np.flatnonzero(np.isfinite(best))
            for j in hit[np.argsort(best[hit])][: self.max_pairs]:
                key = (int(a[j]) + 1, int(b[j]) + 1)
                key = (min(key), max(key))
                dj, t = float(best[j]), float(tw[best_k[j]])
                if key not in self.worst or dj < self.worst[key][0]:
                    self.worst[key] = (dj, t)
                self.min_seen = min(self.min_seen, dj)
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
