"""Streaming metrics for rehearsals: O(N·k) memory whatever the show's length.

Error distributions are kept as 1 mm histograms (exact RMS and max, p95 to 1 mm);
samples are buffered and binned in batches (one ``bincount`` per ~1 M values,
not per step). Also: point-in-polygon for the geofence.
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
        self.sum_sq += float(np.dot(e, e))
        self.max = max(self.max, float(e.max()))
        self._buf.append(np.minimum(e * (1.0 / _BIN), _BINS).astype(np.int32))
        self._buffered += int(e.size)
        if self._buffered >= self.batch:
            self._flush()

    def _flush(self) -> None:
        if self._buf:
            self.hist += np.bincount(np.concatenate(self._buf), minlength=_BINS + 1)
            self._buf.clear()
            self._buffered = 0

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
    """:func:`min_separation` for a sequence of fleet positions (placeholder)."""

    def min_separation(self, pos: F64, mask: np.ndarray | None = None) -> tuple[float, int, int]:
        return min_separation(pos, mask)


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
