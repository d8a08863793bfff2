"""Streaming metrics for rehearsals: O(N·k) memory whatever the show's length.

Error distributions are kept as 1 mm histograms (exact RMS and max, p95 to 1 mm);
samples are buffered and binned in batches (one ``bincount`` per ~1 M values, or
per call once a call brings 100 k, not per step). Also: point-in-polygon for the geofence.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from shared.frames import F64

__all__ = ["ErrorStats", "SeparationTracker", "inside_polygon", "min_separation"]

_BIN = 0.001
_BINS = 100_000  # 100 m


@dataclass
class ErrorStats:
    """Running RMS / p95 / max of non-negative errors (m)."""

    count: int = 0
    sum_sq: float = 0.0
    max: float = 0.0
    hist: np.ndarray = field(default_factory=lambda: np.zeros(_BINS + 1, dtype=np.int64))
    batch: int = 1_000_000
    _buf: list[np.ndarray] = field(default_factory=list, repr=False)
    _buffered: int = 0

    def add(self, err: F64) -> None:
        if err.size == 0:
            return
        e = err.ravel()
        self.count += int(e.size)
        self.sum_sq += float(np.einsum("i,i->", e, e))  # not BLAS: see sim.rehearsal
        top = float(e.max())
        self.max = max(self.max, top)
        b = e * (1.0 / _BIN)
        if top >= _BINS * _BIN:
            np.minimum(b, _BINS, out=b)
        idx = b.astype(np.intp)  # bincount's own index type: no second cast
        if idx.size >= _BINS:  # big enough to bin on its own: no copy into a batch
            self._bin(idx)
            return
        self._buf.append(idx)
        self._buffered += int(e.size)
        if self._buffered >= self.batch:
            self._flush()

    def _flush(self) -> None:
        if self._buf:
            self._bin(np.concatenate(self._buf))
            self._buf.clear()
            self._buffered = 0

    def _bin(self, idx: np.ndarray) -> None:
        counts = np.bincount(idx)  # as long as the largest bin used, not all 100 m
        self.hist[: counts.size] += counts

    def quantile(self, q: float) -> float:
        if self.count == 0:
            return 0.0
        self._flush()
        c = np.cumsum(self.hist)
        k = int(np.searchsorted(c, q * self.count))
        return min((k + 1) * _BIN, self.max)

    def summary(self) -> dict[str, float]:
        rms = (self.sum_sq / self.count) ** 0.5 if self.count else 0.0
        return {
            "rms": round(rms, 5),
            "p95": round(self.quantile(0.95), 5),
            "max": round(self.max, 5),
        }


def min_separation(pos: F64, mask: np.ndarray | None = None) -> tuple[float, int, int]:
    """Smallest pairwise distance among the drones in ``mask`` and the pair (rows)."""
    idx = np.flatnonzero(mask) if mask is not None else np.arange(pos.shape[0])
    if idx.size < 2:
        return float("inf"), -1, -1
    d, j = cKDTree(pos[idx]).query(pos[idx], k=2)
    k = int(np.argmin(d[:, 1]))
    return float(d[k, 1]), int(idx[k]), int(idx[j[k, 1]])


class SeparationTracker:
    """:func:`min_separation` for a sequence of fleet positions, same answers, fewer trees.

    On a refresh the answer is computed in full (k-d tree) and the candidate pairs
    within ``cut + margin`` are kept, ``cut`` being that answer (capped) plus
    ``margin``. Until some drone has moved more than ``margin / 2`` relative to the
    fleet's mean motion, every pair distance has changed by less than ``margin``,
    so every pair now closer than ``cut`` is a candidate: the closest candidate
    pair is the answer whenever it is closer than ``cut`` and unique (ties and
    anything else fall back to the full computation, which also breaks ties).
    """

    def __init__(self, margin: float = 1.0) -> None:
        self.margin = margin
        self._ref: F64 | None = None
        self._pairs = np.zeros((0, 2), dtype=np.int64)
        self._pairs_t = (self._pairs[:, 0], self._pairs[:, 1])
        self._cut = 0.0
        self.full = 0  # full computations (refreshes and fallbacks), for tests

    def min_separation(self, pos: F64, mask: np.ndarray | None = None) -> tuple[float, int, int]:
        if self._stale(pos):
            return self._refresh(pos, mask)
        a, b = self._pairs_t
        if mask is not None and not mask.all():
            both = mask[a] & mask[b]
            a, b = a[both], b[both]
        if a.size == 0:
            return self._full(pos, mask)
        pt = pos.T  # (3, N): contiguous rows for a column-major fleet
        d = pt.take(b, axis=1)
        d -= pt.take(a, axis=1)
        # (dx² + dy²) + dz², then √: the k-d tree's own arithmetic, so equal to the last bit.
        d *= d
        dist = d[0]
        dist += d[1]
        dist += d[2]
        np.sqrt(dist, out=dist)
        k = int(np.argmin(dist))
        dk = float(dist[k])
        if dk >= self._cut or int(np.count_nonzero(dist == dk)) > 1:
            return self._full(pos, mask)
        return dk, int(a[k]), int(b[k])

    def _full(self, pos: F64, mask: np.ndarray | None) -> tuple[float, int, int]:
        self.full += 1
        return min_separation(pos, mask)

    def _stale(self, pos: F64) -> bool:
        if self._ref is None or self._ref.shape != pos.shape:
            return True
        u = pos - self._ref
        u -= u.mean(axis=0)
        return bool(np.einsum("ij,ij->i", u, u).max() > 0.25 * self.margin**2)

    def _refresh(self, pos: F64, mask: np.ndarray | None) -> tuple[float, int, int]:
        out = self._full(pos, mask)
        self._ref = pos.copy(order="K")
        n = pos.shape[0]
        if n < 2:
            self._pairs, self._cut = np.zeros((0, 2), dtype=np.int64), 0.0
            self._pairs_t = (self._pairs[:, 0], self._pairs[:, 1])
            return out
        tree = cKDTree(pos)
        d_all = float(np.asarray(tree.query(pos, k=2)[0])[:, 1].min())
        cut = min(out[0], 2.0 * d_all) + self.margin
        pairs = tree.query_pairs(cut + self.margin, output_type="ndarray")
        self._pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self._pairs_t = (self._pairs[:, 0].copy(), self._pairs[:, 1].copy())
        self._cut = cut
        return out


def inside_polygon(xy: F64, polygon: F64) -> np.ndarray:
    """(N,) bool: which points (N, 2) lie inside a simple polygon (V, 2) (even-odd rule)."""
    x, y = xy[:, 0], xy[:, 1]
    inside = np.zeros(xy.shape[0], dtype=bool)
    v = polygon.shape[0]
    for k in range(v):  # loop over the fence's edges, not the drones
        x1, y1 = polygon[k]
        x2, y2 = polygon[(k + 1) % v]
        crosses = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < xc)
    return inside
