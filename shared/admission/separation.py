"""Minimum pairwise separation of drones in the air, one k-d tree per window of samples.

A pair with both drones below the ground height (z up, m) is left out: operators
place them about a metre apart on their pads, closer than any in-flight minimum.
A pair with one drone up counts (one flying over, beside or down onto a parked
drone is a conflict; the homes and touchdown spots themselves are checked apart by
``takeoff.home_spacing`` / ``landing.occupied``). Two drones both below the ground
height still count when closer than ``ground_sep`` (the least pad spacing): two
drones on their pads are never that close, so one of them is sliding low over the
launch area onto the other. For each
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
from shared.geometry import closest_approach

__all__ = ["SeparationCheck", "min_separation_naive"]


@dataclass
class SeparationCheck:
    """Accumulates close pairs over samples; ``finding()`` reports the worst pairs."""

    min_sep: float
    ground_height: float
    max_pairs: int = 10
    ground_sep: float = 0.0
    """A pair with both drones low counts when closer than this (m); 0: never."""
    count: int = 0
    ground_count: int = 0
    worst: dict[tuple[int, int], tuple[float, float]] = field(default_factory=dict)
    min_seen: float = float("inf")
    _carry: tuple[float, F64] | None = field(default=None, repr=False)

    def update(self, ts: F64, pos: F64, stride: int = 10) -> None:
        """Fold in positions (T, N, 3) at times ts (T,), local frame, m.

        Between consecutive samples a drone is taken to move in a straight line, and a
        pair-sample's distance is the pair's closest approach over the step that starts
        at that sample (two drones crossing at 16 m/s relative come up to 0.8 m closer
        between 0.1 s samples than at either). The last sample waits for the next call
        (or :meth:`finding`) to close its step, so chunk edges lose nothing.

        One tree per window of ``stride`` samples, built on every drone at the window's
        middle sample and queried with the radius grown by the two largest displacements
        (m) of any drone from its middle position over the window and the sample that
        closes it: a straight step between two points within that radius stays within
        it, so no pair closer than the limit anywhere in the window is missed. The exact
        closest approaches of the candidates are then taken step by step.
        """
        if self._carry is not None:
            ct, cp = self._carry
            ts = np.concatenate(([ct], ts))
            pos = np.concatenate((cp[None], pos))
        self._carry = (float(ts[-1]), np.array(pos[-1], copy=True))
        self._scan(ts, pos, stride, len(ts) - 1)

    def _flush(self) -> None:
        if self._carry is not None:
            t, p = self._carry
            self._carry = None
            self._scan(np.array([t]), p[None], 1, 1)

    def _scan(self, ts: F64, pos: F64, stride: int, counted: int) -> None:
        """Pair-samples 0..counted-1 of (ts, pos); sample k's step ends at sample k + 1
        where there is one (else it is the point itself)."""
        if pos.shape[1] < 2:
            return
        up_all = pos[..., 2] >= self.ground_height  # (T, N)
        for w0 in range(0, counted, stride):
            n_w = min(stride, counted - w0)
            ext = pos[w0 : w0 + n_w + 1]  # the window's samples and the one closing it
            up_ext = up_all[w0 : w0 + n_w + 1]
            # A pair counts while either drone is up: one flying over, beside or down onto
            # a parked drone is a conflict; only two drones both on their pads are not.
            if not self.ground_sep and not np.count_nonzero(up_ext):
                continue
            p = ext[n_w // 2]
            dev = norm3(ext - p).max(axis=0)  # (N,) m
            top2 = float(np.sum(np.partition(dev, -2)[-2:])) if len(dev) > 2 else float(dev.sum())
            reach = max(self.min_sep, self.ground_sep)  # the larger of the two limits
            r = reach + top2 + 1e-9
            tree = cKDTree(p, balanced_tree=False, compact_nodes=False)
            cand = tree.query_pairs(r, output_type="ndarray")
            if len(cand) and top2 > 0.0:
                ca, cb = cand[:, 0], cand[:, 1]
                keep = norm3(p[ca] - p[cb]) - dev[ca] - dev[cb] < reach + 1e-9
                cand = cand[keep]
            if not len(cand):
                continue
            a, b = cand[:, 0], cand[:, 1]
            rel = ext[:, a] - ext[:, b]  # (W + 1 or W, P, 3)
            r0 = rel[:n_w]
            tk = ts[w0 : w0 + n_w]
            d = norm3(r0)  # (W, P)
            t_at = np.broadcast_to(tk[:, None], d.shape).copy()
            up = up_ext[:n_w, a] | up_ext[:n_w, b]
            m = len(rel) - 1  # steps with an end sample: W, or W - 1 at the very end
            if m > 0:
                d[:m], f = closest_approach(r0[:m], rel[1 : m + 1] - r0[:m])
                t_at[:m] = tk[:m, None] + f * (ts[w0 + 1 : w0 + m + 1] - tk[:m])[:, None]
                up[:m] |= up_ext[1 : m + 1, a] | up_ext[1 : m + 1, b]
            close = (d < self.min_sep) & up
            if self.ground_sep:
                low = (d < self.ground_sep) & ~up
                self.ground_count += int(low.sum())
                close |= low
            if not close.any():
                continue
            self.count += int(close.sum())
            dm = np.where(close, d, np.inf)
            best_k = np.argmin(dm, axis=0)
            cols = np.arange(dm.shape[1])
            best = dm[best_k, cols]
            best_t = t_at[best_k, cols]
            hit = np.flatnonzero(np.isfinite(best))
            for j in hit[np.argsort(best[hit])][: self.max_pairs]:
                key = (int(a[j]) + 1, int(b[j]) + 1)
                key = (min(key), max(key))
                dj, t = float(best[j]), float(best_t[j])
                if key not in self.worst or dj < self.worst[key][0]:
                    self.worst[key] = (dj, t)
                self.min_seen = min(self.min_seen, dj)
            if len(self.worst) > 4 * self.max_pairs:
                keep = sorted(self.worst.items(), key=lambda kv: kv[1][0])[: self.max_pairs]
                self.worst = dict(keep)

    def finding(self) -> Finding | None:
        self._flush()
        if not self.count:
            return None
        top = sorted(self.worst.items(), key=lambda kv: kv[1][0])[: self.max_pairs]
        (a, b), (d, t) = top[0]
        listed = ", ".join(f"{i}–{j} {dd:.2f} m at {tt:.1f} s" for (i, j), (dd, tt) in top)
        drones = sorted({s for (i, j), _ in top for s in (i, j)})
        low = (
            f"; {self.ground_count} of them with both drones below {self.ground_height:g} m,"
            f" closer than ground_spacing = {self.ground_sep:g} m"
            if self.ground_count
            else ""
        )
        return Finding(
            severity="error",
            rule="separation.min_distance",
            message=(
                f"drones {a} and {b} come {d:.2f} m apart at t = {t:.2f} s, below "
                f"limits.min_separation = {self.min_sep:.3g} m ({self.count} close pair-samples;"
                f" worst pairs: {listed}{low})"
            ),
            drones=drones,
            t=round(t, 3),
            value=round(d, 4),
            limit=self.min_sep,
            count=self.count,
        )


def min_separation_naive(pos: F64, ground_height: float) -> float:
    """Reference all-pairs minimum distance (m) over positions (T, N, 3): O(T·N²), each
    step's closest approach with straight moves between samples, pairs with a drone up."""
    best = float("inf")
    up_all = pos[..., 2] >= ground_height
    for k in range(pos.shape[0]):
        p = pos[k]
        rel = p[:, None, :] - p[None, :, :]
        up = up_all[k][:, None] | up_all[k][None, :]
        if k + 1 < pos.shape[0]:
            q = pos[k + 1]
            d, _ = closest_approach(rel, q[:, None, :] - q[None, :, :] - rel)
            up = up | up_all[k + 1][:, None] | up_all[k + 1][None, :]
        else:
            d = norm3(rel)
        d[~up] = np.inf  # both on the ground: not a conflict
        np.fill_diagonal(d, np.inf)
        if d.size:
            best = min(best, float(d.min()))
    return best
