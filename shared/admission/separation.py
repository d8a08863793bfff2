"""Minimum pairwise separation of drones in the air, one k-d tree per window of samples.

A pair with both drones below the ground height (z up, m) is left out: operators
place them about a metre apart on their pads, closer than any in-flight minimum.
A pair with one drone up counts (one flying over, beside or down onto a parked
drone is a conflict; the homes and touchdown spots themselves are checked apart by
``takeoff.home_spacing`` / ``landing.occupied``). For each
window of samples only the pairs that can come closer than the limit are
produced (``query_pairs``), so the cost is O(N log N) per window instead of
the all-pairs O(N²) per sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from shared.admission.findings import Finding
from shared.admission.sampling import norm3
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

    def update(self, ts: F64, pos: F64, stride: int = 10) -> None:
        """Fold in positions (T, N, 3) at times ts (T,), local frame, m.

        One tree per window of ``stride`` samples, built on every drone
        at the window's middle sample and queried with the radius grown by the
        two largest displacements (m) of any drone from its middle position
        within the window: at every sample of the window a pair is at least
        ``d_mid − dev_a − dev_b`` apart, so no pair closer than the limit at a
        sample is missed. The exact distances of the candidates are then taken
        at every sample.
        """
        up_all = pos[..., 2] >= self.ground_height  # (T, N)
        for w0 in range(0, pos.shape[0], stride):
            win = pos[w0 : w0 + stride]
            tw = ts[w0 : w0 + stride]
            up = up_all[w0 : w0 + stride]
            mid = len(win) // 2
            # A pair counts while either drone is up: one flying over, beside or down onto
            # a parked drone is a conflict; only two drones both on their pads are not.
            if pos.shape[1] < 2 or not np.count_nonzero(up):
                continue
            idx = np.arange(pos.shape[1])
            wa = win
            p = wa[mid]
            dev = norm3(wa - p).max(axis=0)  # (N,) m
            top2 = float(np.sum(np.partition(dev, -2)[-2:])) if len(idx) > 2 else float(dev.sum())
            r = self.min_sep + top2 + 1e-9
            tree = cKDTree(p, balanced_tree=False, compact_nodes=False)
            cand = tree.query_pairs(r, output_type="ndarray")
            if len(cand) and top2 > 0.0:
                ca, cb = cand[:, 0], cand[:, 1]
                keep = norm3(p[ca] - p[cb]) - dev[ca] - dev[cb] < self.min_sep + 1e-9
                cand = cand[keep]
            if not len(cand):
                continue
            a, b = idx[cand[:, 0]], idx[cand[:, 1]]
            d = norm3(win[:, a] - win[:, b])  # (W, P)
            close = (d < self.min_sep) & (up[:, a] | up[:, b])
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
        p = pos[k]
        up = p[:, 2] >= ground_height
        d2 = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
        d2[~(up[:, None] | up[None, :])] = np.inf  # both on the ground: not a conflict
        np.fill_diagonal(d2, np.inf)
        if d2.size:
            best = min(best, float(np.sqrt(d2.min())))
    return best
