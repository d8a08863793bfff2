"""Streaming metrics for rehearsals: O(N·k) memory whatever the show's length.

Error distributions are kept as 1 mm histograms (exact RMS and max, p95 to 1 mm).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from shared.frames import F64

__all__ = ["ErrorStats", "min_separation"]

_BIN = 0.001
_BINS = 100_000  # 100 m


@dataclass
class ErrorStats:
    """Running RMS / p95 / max of non-negative errors (m)."""

    count: int = 0
    sum_sq: float = 0.0
    max: float = 0.0
    hist: np.ndarray = field(default_factory=lambda: np.zeros(_BINS + 1, dtype=np.int64))

    def add(self, err: F64) -> None:
        if err.size == 0:
            return
        self.count += int(err.size)
        self.sum_sq += float(np.dot(err.ravel(), err.ravel()))
        self.max = max(self.max, float(err.max()))
        idx = np.minimum((err.ravel() / _BIN).astype(np.int64), _BINS)
        self.hist += np.bincount(idx, minlength=_BINS + 1)

    def quantile(self, q: float) -> float:
        if self.count == 0:
            return 0.0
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
