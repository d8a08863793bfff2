"""Streaming metrics for rehearsals: O(N·k) memory whatever the show's length.

Error distributions are kept as histograms (exact RMS and max; quantiles to 1 mm below
100 m and to 0.01 % of the value above it, up to 10 000 km: see :class:`ErrorStats`);
samples are buffered and binned in batches (one ``bincount`` per ~1 M values, or
per call once a call brings 100 k, not per step). Also: point-in-polygon for the geofence,
the separation (pairs with a drone in the air; at points, or swept along the straight
segments between two sets of positions) and the minimum altitude away from the homes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from shared.admission.findings import AdmissionConfig
from shared.admission.geofence import signed_distance
from shared.admission.kinematics import away_from_homes
from shared.frames import F64
from shared.geometry import closest_approach

_ADMISSION = AdmissionConfig()  # its home_tolerance: where min_altitude does not apply

__all__ = [
    "ErrorStats",
    "SeparationTracker",
    "min_altitude_away",
    "min_separation",
    "outside_fence",
    "round_down",
    "round_up",
    "sweep_distances",
    "sweep_separation",
]

_BIN = 0.001  # m, width of the linear bins
_BINS = 100_000  # linear bins: [0, 100 m)
_LIN_TOP = _BINS * _BIN  # m
# Above 100 m (a diverged run) log-spaced bins of relative width _REL: a diverged run's
# p95 is then its own, not the 100 m top of the linear range, at bounded memory (the
# histogram only grows to the largest bin used: 115 k more bins, 0.9 MB, at _TOP).
_REL = 1e-4
_LOG_STEP = math.log1p(_REL)
_TOP = 1e7  # m: larger errors (and non-finite ones) share the last bin
_LAST = _BINS + math.ceil(math.log(_TOP / _LIN_TOP) / _LOG_STEP)


def round_down(x: float, digits: int) -> float:
    """``x`` to ``digits`` decimals, rounded towards −∞: a reported minimum (separation,
    altitude) is never above the one flown, so the verdict on it cannot pass a minimum
    round() lifted onto its limit (0.99996 m → 1.0 against a 1.0 m limit). Float noise
    within 1e-6 of the last digit (1.5 computed as 1.4999999999999998) stays on it."""
    if not math.isfinite(x):
        return x
    s = 10.0**digits
    return math.floor(x * s + 1e-6) / s


def round_up(x: float, digits: int) -> float:
    """``x`` to ``digits`` decimals, rounded towards +∞: a reported maximum (speed,
    altitude, acceleration) is never below the one flown (see :func:`round_down`)."""
    if not math.isfinite(x):
        return x
    s = 10.0**digits
    return math.ceil(x * s - 1e-6) / s


@dataclass
class ErrorStats:
    """Running RMS / p95 / max of non-negative errors (m).

    Quantiles come from a histogram: 1 mm bins below 100 m, log-spaced bins of 0.01 %
    relative width from 100 m to 10 000 km, so a quantile is exact to 1 mm below 100 m
    and to 0.01 % of its value above (upper bin edge, never above the max). Errors past
    10 000 km, or non-finite, share the last bin (a quantile there reads the max)."""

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
        if math.isnan(top):  # a blown-up state: an unbounded error, not a 0 m one
            top = math.inf
        self.max = max(self.max, top)
        b = e * (1.0 / _BIN)
        far = None
        if top >= _LIN_TOP:
            far = ~(e < _LIN_TOP)  # NaN included
            b[far] = 0.0  # cast below, then rebinned on the log scale
        idx = b.astype(np.intp)  # bincount's own index type: no second cast
        if far is not None:
            idx[far] = _log_bins(e[far])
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
        if counts.size > self.hist.size:  # log bins used: grow only as far as needed
            self.hist = np.concatenate(
                (self.hist, np.zeros(counts.size - self.hist.size, dtype=np.int64))
            )
        self.hist[: counts.size] += counts

    def quantile(self, q: float) -> float:
        """The ``q`` quantile (m): the upper edge of the bin holding it, capped at the max."""
        if self.count == 0:
            return 0.0
        self._flush()
        c = np.cumsum(self.hist)
        k = int(np.searchsorted(c, q * self.count))
        if k < _BINS:
            edge = (k + 1) * _BIN
        elif k >= _LAST:
            edge = math.inf
        else:
            edge = _LIN_TOP * math.exp((k - _BINS + 1) * _LOG_STEP)
        return min(edge, self.max)

    def summary(self) -> dict[str, float]:
        rms = (self.sum_sq / self.count) ** 0.5 if self.count else 0.0
        return {
            "rms": round(rms, 5),
            "p95": round(self.quantile(0.95), 5),
            "max": round(self.max, 5),
        }


def _log_bins(e: np.ndarray) -> np.ndarray:
    """Bin indices of errors e ≥ 100 m (or NaN): ``_BINS + ⌊ln(e / 100 m) / ln(1 + _REL)⌋``,
    at most ``_LAST``."""
    # NaN and anything past _TOP clamp to 2 × _TOP: past the last edge, so into _LAST
    x = np.log(np.minimum(np.nan_to_num(e, nan=2.0 * _TOP), 2.0 * _TOP) * (1.0 / _LIN_TOP))
    x *= 1.0 / _LOG_STEP
    k: np.ndarray = x.astype(np.intp)
    k += _BINS
    np.minimum(k, _LAST, out=k)
    return k


def min_separation(pos: F64, air: np.ndarray | None = None) -> tuple[float, int, int]:
    """Smallest pairwise distance (m) and the pair (rows, lower first).

    ``air`` (N,) marks the drones in the air: a pair counts unless both of its drones
    are on the ground (drones parked about a metre apart on their pads are not a
    conflict, a drone hovering over a parked one is). None: every pair counts.
    """
    n = pos.shape[0]
    if n < 2:
        return math.inf, -1, -1
    rows = np.arange(n) if air is None else np.flatnonzero(air)
    if rows.size == 0:
        return math.inf, -1, -1
    d, j = cKDTree(pos).query(pos[rows], k=2)
    k = int(np.argmin(d[:, 1]))
    i = int(rows[k])
    # two drones at one point: the query may list the other one first
    o = int(j[k, 1]) if int(j[k, 0]) == i else int(j[k, 0])
    return float(d[k, 1]), min(i, o), max(i, o)


def sweep_distances(
    p0: F64, p1: F64, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach of the pairs (a, b) while every drone moves on the straight line
    from ``p0`` to ``p1`` (N, 3) at constant speed: distances (m) and the fraction
    s ∈ [0, 1] of the way at which each pair is closest."""
    q0, q1 = p0.T, p1.T  # (3, N): contiguous rows for a column-major fleet
    r0 = q0.take(b, axis=1)
    r0 -= q0.take(a, axis=1)
    dr = q1.take(b, axis=1)
    dr -= q1.take(a, axis=1)
    dr -= r0
    return closest_approach(r0, dr, axis=0)


def sweep_separation(
    p0: F64, p1: F64, air: np.ndarray | None = None, upper: float | None = None
) -> tuple[float, int, int, float]:
    """Smallest distance (m) between two drones anywhere on the straight segments from
    ``p0`` to ``p1`` (N, 3), the pair (rows) and the fraction s of the way, computed in
    full: the plain computation :meth:`SeparationTracker.sweep` replaces.

    ``air`` as in :func:`min_separation` (a drone in the air at either end). Pairs are
    found with a k-d tree of the segments' midpoints, the radius grown by the two
    largest half-displacements (less the fleet's mean motion, which moves no pair).
    """
    n = p1.shape[0]
    rows = np.arange(n) if air is None else np.flatnonzero(air)
    if n < 2 or rows.size == 0:
        return math.inf, -1, -1, 0.0
    hi = min_separation(p1, air)[0] if upper is None else upper
    mid = 0.5 * (p0 + p1)
    delta = p1 - p0
    delta -= delta.mean(axis=0)
    h = 0.5 * np.sqrt(np.einsum("ij,ij->i", delta, delta))
    top2 = float(np.sum(np.partition(h, -2)[-2:])) if n > 2 else float(h.sum())
    r = hi + top2 + 1e-9
    near = cKDTree(mid[rows]).sparse_distance_matrix(cKDTree(mid), r, output_type="ndarray")
    a = rows[near["i"]]
    b = near["j"].astype(np.int64)
    keep = a < b
    if air is not None:
        keep |= (a > b) & ~air[b]  # an air-ground pair is listed once, from the air side
    a, b = a[keep], b[keep]
    if a.size == 0:
        return math.inf, -1, -1, 0.0
    dist, s = sweep_distances(p0, p1, a, b)
    k = int(np.argmin(dist))
    i, j = int(a[k]), int(b[k])
    return float(dist[k]), min(i, j), max(i, j), float(s[k])


class SeparationTracker:
    """:func:`min_separation` and :func:`sweep_separation` for a sequence of fleet
    positions, same answers, fewer trees.

    On a refresh the answer is computed in full (k-d tree) and the candidate pairs
    within ``cut + margin`` are kept, ``cut`` being that answer (capped) plus
    ``margin``. Until some drone has moved more than ``margin / 2`` relative to the
    fleet's mean motion, every pair distance has changed by less than ``margin``,
    so every pair now closer than ``cut`` is a candidate: the closest candidate
    pair is the answer whenever it is closer than ``cut`` and unique (ties and
    anything else fall back to the full computation, which also breaks ties).
    A sweep (straight segments from the previous positions to these) holds the same
    way: a drone's deviation from the reference along the segment is at most the
    larger of its deviations at the two ends.
    """

    def __init__(self, margin: float = 1.0, hot_margin: float = 0.5) -> None:
        self.margin, self.hot_margin = margin, hot_margin
        self._ref: F64 | None = None
        self._pairs = np.zeros((0, 2), dtype=np.int64)
        self._pairs_t = (self._pairs[:, 0], self._pairs[:, 1])
        self._cut = 0.0
        self._prev: F64 | None = None
        self._prev_air: np.ndarray | None = None
        self._refs = self._prev_refs = 0  # refreshes so far, and at the last sweep
        # sweeps: the candidates within 2 × hot_margin of the closest, at _hot_ref
        self._hot_ref: F64 | None = None
        self._hot_air: np.ndarray | None = None
        self._hot = (self._pairs[:, 0], self._pairs[:, 1])
        self.full = 0  # full computations (refreshes and fallbacks), for tests

    def min_separation(self, pos: F64, mask: np.ndarray | None = None) -> tuple[float, int, int]:
        if self._stale(pos):
            return self._refresh(pos, mask)
        a, b = self._candidates(mask)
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

    def sweep(self, pos: F64, air: np.ndarray | None = None) -> tuple[float, int, int, float]:
        """Closest approach since the previous ``sweep`` call, the drones taken to move on
        straight lines from the positions then to ``pos`` (the first call: at ``pos``):
        (distance m, pair rows, fraction s of the way). ``air`` (N,) as in
        :func:`min_separation`, a drone counting as in the air if it was at either end."""
        p0 = pos if self._prev is None else self._prev
        both = air
        if air is not None and self._prev_air is not None:
            both = air | self._prev_air
        # p0 passed the staleness test against the reference of the last call
        out = self._sweep(p0, pos, both, self._refs != self._prev_refs)
        if self._prev is None or self._prev.shape != pos.shape:
            self._prev = pos.copy(order="K")
        else:
            np.copyto(self._prev, pos)
        self._prev_air = None if air is None else air.copy()
        self._prev_refs = self._refs
        return out

    def _sweep(
        self, p0: F64, p1: F64, air: np.ndarray | None, check_p0: bool
    ) -> tuple[float, int, int, float]:
        hm = 0.5 * self.hot_margin
        # The hot pairs: those of the candidates within 2 × hot_margin of the closest at
        # _hot_ref, a position no further than (margin − hot_margin) / 2 from the
        # reference. While no drone deviates more than hot_margin / 2 from _hot_ref (less
        # the mean motion) at both ends of the segment, and so all along it, the
        # candidates still hold and the closest pair on the segment is a hot one (when
        # closer than the cut). p0 was checked against _hot_ref on the last call.
        if (
            self._hot_ref is not None
            and not check_p0
            and _same_mask(air, self._hot_air)
            and _deviation(p1, self._hot_ref) <= hm
        ):
            a, b = self._hot
            dist, s = sweep_distances(p0, p1, a, b)
            k = int(np.argmin(dist))
            dk = float(dist[k])
            if dk < self._cut:
                i, j = int(a[k]), int(b[k])
                return dk, min(i, j), max(i, j), float(s[k])
            self.full += 1
            return sweep_separation(p0, p1, air)
        self._hot_ref = None
        dev = math.inf if self._ref is None else _deviation(p1, self._ref)
        if dev > 0.5 * self.margin or (check_p0 and self._stale(p0)):
            d_pt = self._refresh(p1, air)[0]
            dev = 0.0
            if self._stale(p0):  # moved too far for the new candidates: all pairs in reach
                self.full += 1
                return sweep_separation(p0, p1, air, upper=d_pt)
        a, b = self._candidates(air)
        if a.size == 0:
            self.full += 1
            return sweep_separation(p0, p1, air)
        dist, s = sweep_distances(p0, p1, a, b)
        k = int(np.argmin(dist))
        dk = float(dist[k])
        if dk >= self._cut:
            self.full += 1
            return sweep_separation(p0, p1, air)
        if dev + hm <= 0.5 * self.margin:
            d1 = _distances(p1, a, b)
            keep = d1 < float(d1.min()) + 2.0 * self.hot_margin
            self._hot = (a[keep], b[keep])
            self._hot_ref = p1.copy(order="K")
            self._hot_air = None if air is None else air.copy()
        i, j = int(a[k]), int(b[k])
        return dk, min(i, j), max(i, j), float(s[k])

    def _candidates(self, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        a, b = self._pairs_t
        if mask is not None and not mask.all():
            either = mask[a] | mask[b]
            a, b = a[either], b[either]
        return a, b

    def _full(self, pos: F64, mask: np.ndarray | None) -> tuple[float, int, int]:
        self.full += 1
        return min_separation(pos, mask)

    def _stale(self, pos: F64) -> bool:
        return self._ref is None or _deviation(pos, self._ref) > 0.5 * self.margin

    def _refresh(self, pos: F64, mask: np.ndarray | None) -> tuple[float, int, int]:
        self.full += 1
        self._refs += 1
        self._ref = pos.copy(order="K")
        n = pos.shape[0]
        if n < 2:
            self._pairs, self._cut = np.zeros((0, 2), dtype=np.int64), 0.0
            self._pairs_t = (self._pairs[:, 0], self._pairs[:, 1])
            return math.inf, -1, -1
        tree = cKDTree(pos)
        d, j = tree.query(pos, k=2)  # one query: the answer (as min_separation) and d_all
        d_all = float(d[:, 1].min())
        rows = np.arange(n) if mask is None else np.flatnonzero(mask)
        out: tuple[float, int, int] = (math.inf, -1, -1)
        if rows.size:
            k = int(rows[int(np.argmin(d[rows, 1]))])
            o = int(j[k, 1]) if int(j[k, 0]) == k else int(j[k, 0])
            out = (float(d[k, 1]), min(k, o), max(k, o))
        cut = min(out[0], 2.0 * d_all) + self.margin
        pairs = tree.query_pairs(cut + self.margin, output_type="ndarray")
        self._pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self._pairs_t = (self._pairs[:, 0].copy(), self._pairs[:, 1].copy())
        self._cut = cut
        return out


def _deviation(pos: F64, ref: F64) -> float:
    """The furthest (m) any drone has moved from ``ref`` relative to the fleet's mean motion."""
    if ref.shape != pos.shape:
        return math.inf
    u = pos - ref
    u -= u.mean(axis=0)
    return math.sqrt(float(np.einsum("ij,ij->i", u, u).max()))


def _same_mask(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(a, b))


def _distances(pos: F64, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|pos[b] − pos[a]| (m) per pair."""
    pt = pos.T
    d = pt.take(b, axis=1)
    d -= pt.take(a, axis=1)
    d *= d
    dist: np.ndarray = d[0]
    dist += d[1]
    dist += d[2]
    np.sqrt(dist, out=dist)
    return dist


def min_altitude_away(
    pos: F64, homes: F64, below: float = math.inf, tree: cKDTree | None = None
) -> float:
    """Lowest altitude (m) in positions (T, N, 3) of a drone more than the admission's
    ``home_tolerance`` (horizontal, m) from every home (N, 3): the rule of
    ``limits.min_altitude`` (a drone may be low over any home, taking off or landing).
    Only samples below ``below`` are looked at (a running minimum: pass the lowest so
    far and fewer homes are searched); inf when there is none."""
    if pos.size == 0:
        return math.inf
    z = pos[..., 2]
    if float(z.min()) >= below:
        return math.inf
    hxy = np.ascontiguousarray(homes[:, :2])
    low = away_from_homes(pos, z, below, hxy, cKDTree(hxy) if tree is None else tree, _ADMISSION)
    return float(low.min())


def outside_fence(xy: F64, fence: F64, convex: bool | None = None) -> int:
    """How many points ``xy`` (N, 2) lie outside the geofence polygon ``fence`` (V, 2), both
    in the local frame (m): :func:`shared.admission.geofence.signed_distance` below zero (a
    point on the edge is inside). ``convex``: :func:`~shared.admission.geofence.is_convex`
    of the fence, when the caller already has it."""
    return int(np.count_nonzero(signed_distance(xy, fence, convex=convex) < 0.0))
