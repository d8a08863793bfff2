"""Sampled per-drone tracks → a ``skyform-show/1`` show dict.

Imported shows become a *fixed* virtual leader (at the centroid of the homes,
on the ground, heading north) and time-varying body offsets; with heading 0
and pitch 0 the body axes are the local axes (forward = north, right = east,
up), so offsets are simply ``position − leader``. Offsets are linearly
interpolated keyframes, thinned by a Ramer–Douglas–Peucker pass over the
whole fleet so that no drone's piecewise-linear path moves more than ``tol``
(m) from the dense samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shared.frames import F64
from shared.importers.lights import LightTrack
from shared.show.model import FORMAT

__all__ = ["Tracks", "thin_keyframes"]

_MAX_LIGHT_KEYS = 20_000


_BLOCK = 256
"""Samples checked per vectorised step of a chord test (bounds the temporaries)."""


def _chord_ok(ts: F64, pos: F64, a: int, b: int, tol2: float) -> bool:
    """True when every sample strictly between a and b is within √tol2 of the chord a→b."""
    pa, d = pos[a], pos[b] - pos[a]
    span = ts[b] - ts[a]
    for k0 in range(a + 1, b, _BLOCK):
        k1 = min(k0 + _BLOCK, b)
        u = ((ts[k0:k1] - ts[a]) / span)[:, None, None]
        dev = pos[k0:k1] - pa
        dev -= d * u
        if np.einsum("knc,knc->kn", dev, dev).max() > tol2:
            return False
    return True


def thin_keyframes(ts: F64, pos: F64, tol: float) -> NDArray[np.intp]:
    """Indices of samples to keep so linear interpolation stays within tol of all.

    ``pos`` is (K, N, C) (positions in m, or colours) at increasing times ts (K,).
    Greedy: from each kept sample, the furthest sample whose chord keeps every
    sample in between within tol (over all drones) is found by galloping
    (doubling the reach, then bisecting), so the work is about K · log(segment)
    · N instead of one pass over everything per split. Every kept chord is
    checked, so the tolerance holds at every sample.
    """
    k = len(ts)
    if k <= 2:
        return np.arange(k)
    tol2 = tol * tol
    keep = [0]
    a, reach = 0, 2
    while a < k - 1:
        good, bad = a + 1, -1
        b = min(a + reach, k - 1)
        while b > good:
            if _chord_ok(ts, pos, a, b, tol2):
                good = b
                if bad < 0:  # still galloping
                    if b == k - 1:
                        break
                    b = min(a + 2 * (b - a), k - 1)
                    continue
            else:
                bad = b
            b = (good + bad) // 2
        keep.append(good)
        reach = max(2, good - a)
        a = good
    return np.asarray(keep, dtype=np.intp)


@dataclass
class Tracks:
    """Dense samples: ts (K,) s, pos (K, N, 3) local (x north, y east, z up), m."""

    ts: F64
    pos: F64
    lights: list[LightTrack] | None = None
    colors: F64 | None = None
    """Dense colours (K, N, 3) at ``ts`` (0–255), instead of ``lights`` (CSV import)."""
    name: str = "imported show"
    limits: dict[str, float] = field(default_factory=dict)
    geofence: list[tuple[float, float]] | None = None
    origin: dict[str, float] | None = None
    notes: list[str] = field(default_factory=list)

    def to_show(self, tol: float = 0.004) -> dict[str, Any]:
        """The show dict (validate it with ``parse_show``); tol: thinning tolerance (m)."""
        ts = self.ts - self.ts[0]
        homes = self.pos[0]
        leader = np.array([homes[:, 0].mean(), homes[:, 1].mean(), 0.0])
        keep = thin_keyframes(ts, self.pos, tol)
        off = np.round(self.pos[keep] - leader, 4)
        duration = float(ts[-1])
        show: dict[str, Any] = {
            "format": FORMAT,
            "name": self.name[:200] or "imported show",
            "drones": int(self.pos.shape[1]),
            "duration": duration,
            "leader": {
                "interp": "smooth",
                "orientation": "keyframes",
                "keyframes": [{"t": 0.0, "pos": leader.tolist()}],
            },
            "formations": {
                "interp": "linear",
                "keyframes": [
                    {"t": float(t), "offsets": o.tolist()}
                    for t, o in zip(ts[keep], off, strict=True)
                ],
            },
        }
        if self.origin:
            show["origin"] = self.origin
        if self.limits:
            show["limits"] = self.limits
        if self.geofence:
            show["geofence"] = {"polygon": [list(p) for p in self.geofence]}
        if self.colors is not None:
            show["lights"] = _thinned_lights(ts, self.colors)
        elif self.lights:
            show["lights"] = _lights(self.lights, duration)
        show["topology"] = {"kind": "knn", "k": 4, "pinned": "all"}
        return show


def _lights(tracks: list[LightTrack], duration: float) -> dict[str, Any]:
    """Colour tracks sampled on the union of their break times (or a 0.1 s grid)."""
    times = np.unique(
        np.clip(np.concatenate([[p[0] for p in tr.points] for tr in tracks]), 0.0, duration)
    )
    # a step is two points at one time: sample just before it as well
    times = np.unique(np.concatenate([times, np.maximum(times - 1e-3, 0.0), [0.0, duration]]))
    times = np.unique(np.round(times, 6))
    if len(times) > _MAX_LIGHT_KEYS:
        times = np.linspace(0.0, duration, _MAX_LIGHT_KEYS)
    cols = np.empty((len(times), len(tracks), 3))
    for i, tr in enumerate(tracks):
        pt = np.array([p[0] for p in tr.points])
        pc = np.array([p[1] for p in tr.points], dtype=np.float64)
        # np.interp takes the right-hand value at a repeated time: the colour after a step
        for c in range(3):
            cols[:, i, c] = np.interp(times, pt + np.arange(len(pt)) * 1e-9, pc[:, c])
    return _thinned_lights(times, cols)


_COLOR_TOL = 1.0
"""Colour thinning tolerance (levels of 255): every sample within one level of its colour.

Exact (< 0.5) keeps ~4× more keyframes on fades: the rounded samples form a
staircase that no chord between two of them follows to within half a level."""


def _thinned_lights(times: F64, cols: F64) -> dict[str, Any]:
    """Linear light keyframes through colour samples (K, N, 3), only where they change."""
    ci = np.clip(np.rint(cols), 0, 255)
    keep = thin_keyframes(times, ci, _COLOR_TOL)
    times, ci = times[keep], ci[keep].astype(int)
    return {
        "interp": "linear",
        "keyframes": [
            {"t": round(float(t), 6), "colors": c.tolist()} for t, c in zip(times, ci, strict=True)
        ],
    }
