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


def thin_keyframes(ts: F64, pos: F64, tol: float) -> NDArray[np.intp]:
    """Indices of samples to keep so linear interpolation stays within tol (m) of all.

    ``pos`` is (K, N, 3). Each pass splits every interval whose worst sample
    (over all drones) is further than tol from the chord, at that sample.
    """
    k = len(ts)
    if k <= 2:
        return np.arange(k)
    keep = np.zeros(k, dtype=bool)
    keep[[0, -1]] = True
    while True:
        idx = np.flatnonzero(keep)
        seg = np.clip(np.searchsorted(idx, np.arange(k), side="right") - 1, 0, len(idx) - 2)
        a, b = idx[seg], idx[seg + 1]
        u = ((ts - ts[a]) / np.maximum(ts[b] - ts[a], 1e-12))[:, None, None]
        err = np.linalg.norm(pos - (pos[a] + (pos[b] - pos[a]) * u), axis=-1).max(axis=1)
        err[idx] = 0.0
        over = err > tol
        if not over.any():
            return idx
        # the worst sample of each offending interval
        best = np.full(len(idx), -1)
        besterr = np.zeros(len(idx))
        cand = np.flatnonzero(over)
        order = cand[np.argsort(err[cand])]
        best[seg[order]] = order
        besterr[seg[order]] = err[order]
        keep[best[best >= 0]] = True


@dataclass
class Tracks:
    """Dense samples: ts (K,) s, pos (K, N, 3) local (x north, y east, z up), m."""

    ts: F64
    pos: F64
    lights: list[LightTrack] | None = None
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
        if self.lights:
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
    ci = np.clip(np.rint(cols), 0, 255).astype(int)
    return {
        "interp": "linear",
        "keyframes": [
            {"t": round(float(t), 6), "colors": c.tolist()} for t, c in zip(times, ci, strict=True)
        ],
    }
