"""Neighbour downwash: a drone below another, inside its wake cone, is pushed down.

Model (an exponential-decay wake, deliberately simple). For a drone j above
drone i, with vertical gap Δz = z_j − z_i > 0 and horizontal distance r::

    R(Δz) = R0 + Δz · tan θ                       (wake radius, linear spreading)
    w     = −v_h · exp(−Δz / L) · (1 − (r / R)²)    if r < R(Δz) and Δz ≤ Δz_max
    w     = 0                                      otherwise

Contributions from several drones above add. ``v_h = √(m g / (2 ρ A))`` is the
hover induced velocity of momentum theory (Leishman, *Principles of Helicopter
Aerodynamics*, 2nd ed., CUP 2006, ch. 2); the exponential decay of the
centre-line velocity with distance below the rotor and the conical spreading
follow the empirical characterisation of small-multirotor downwash by Yeo,
Shrestha, Paley and Atkins, "An empirical model of rotorcraft UAV downwash for
disturbance localization and avoidance", AIAA Atmospheric Flight Mechanics
Conference, 2015. The default constants are nominal for a ~0.5 kg show drone,
not a fit to that paper's data. The result is an extra *air velocity* (m/s,
local frame, z up) that the rehearsal adds to the wind, so both plants take it
through their usual disturbance input.

Candidate pairs come from a k-d tree, refreshed when the displacements since the
last refresh spread by more than ``margin`` (per-axis max − min, as a vector norm),
so every pair distance has changed by less than ``margin``; a pair is kept
only if it can enter the wake within that margin. Each step then evaluates
only those pairs. (A rigid translation of the whole fleet needs no refresh.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from shared.frames import F64

__all__ = ["DownwashModel", "WakeParams", "wake_velocity"]


@dataclass(frozen=True)
class WakeParams:
    """Wake constants: mass kg, rotor disc area m² (all rotors), lengths m, angle deg."""

    mass: float = 0.5
    disc_area: float = 0.10
    rho: float = 1.225
    r0: float = 0.2
    half_angle_deg: float = 10.0
    decay: float = 2.0
    dz_max: float = 8.0

    @property
    def v_h(self) -> float:
        """Hover induced velocity (m/s), momentum theory."""
        return math.sqrt(self.mass * 9.80665 / (2 * self.rho * self.disc_area))

    @property
    def r_max(self) -> float:
        return self.r0 + self.dz_max * math.tan(math.radians(self.half_angle_deg))


def wake_velocity(dz: F64, r: F64, p: WakeParams) -> F64:
    """Vertical air velocity (m/s, ≤ 0) at gap ``dz`` below and ``r`` beside a drone."""
    radius = p.r0 + np.maximum(dz, 0.0) * math.tan(math.radians(p.half_angle_deg))
    inside = (dz > 0.0) & (dz <= p.dz_max) & (r < radius)
    prof = 1.0 - (r / radius) ** 2
    out: F64 = np.where(inside, -p.v_h * np.exp(-dz / p.decay) * prof, 0.0)
    return out


@dataclass
class DownwashModel:
    """Fleet downwash, vectorised over candidate pairs (no loop over drones).

    ``margin`` (m) is the relative motion allowed between candidate refreshes.
    ``max_speed`` is kept for callers that pass it; the refresh no longer needs it.
    """

    params: WakeParams = field(default_factory=WakeParams)
    margin: float = 1.0
    max_speed: float = 8.0
    _pairs: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    _pos_ref: F64 | None = None
    _t_ref: float = -math.inf
    refreshes: int = 0

    def _refresh(self, pos: F64) -> None:
        p = self.params
        m = self.margin
        tan = math.tan(math.radians(p.half_angle_deg))
        # Scale z so that a sphere of radius √2·(r_max+m) holds the whole wake cylinder.
        k = (p.r_max + m) / (p.dz_max + m)
        q = pos * np.array([1.0, 1.0, k])
        pairs = cKDTree(q).query_pairs(math.sqrt(2) * (p.r_max + m), output_type="ndarray")
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        # Keep only pairs that can be inside the wake before the next refresh: with every
        # pair distance changing by less than m, r < R(Δz) = r0 + Δz·tanθ later needs
        # r_now − m < r0 + (|Δz_now| + m)·tanθ now, and |Δz_now| < dz_max + m.
        d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
        adz = np.abs(d[:, 2])
        near = (np.hypot(d[:, 0], d[:, 1]) < p.r0 + (adz + m) * tan + m) & (adz < p.dz_max + m)
        self._pairs = pairs[near]
        self._pos_ref = pos.copy(order="K")
        self.refreshes += 1

    def _stale(self, t: float, pos: F64) -> bool:
        if self._pos_ref is None or t < self._t_ref or self._pos_ref.shape != pos.shape:
            return True
        # Every pair's separation vector changed by at most the per-axis spread of the
        # displacements: |u_i − u_j|² ≤ Σ_axes (max u − min u)².
        u = pos - self._pos_ref
        spread = u.max(axis=0)
        spread -= u.min(axis=0)
        return bool(float((spread * spread).sum()) > self.margin**2)

    def add_to(
        self, out: F64, t: float, pos: F64, airborne: NDArray[np.bool_] | None = None
    ) -> None:
        """Add the downwash air velocity at time t to ``out`` (N, 3) m/s in place."""
        if self._stale(t, pos):
            self._refresh(pos)
        self._t_ref = t
        if self._pairs.size == 0:
            return
        i, j = self._pairs[:, 0], self._pairs[:, 1]
        d = pos[j] - pos[i]
        r = np.hypot(d[:, 0], d[:, 1])
        # Only the lower drone of a pair can be in the other's wake: one evaluation per
        # pair at the gap |Δz|, credited to whichever of i, j is below (a level pair,
        # Δz = 0, is outside every wake, so the choice there does not matter).
        j_above = d[:, 2] > 0.0
        w = wake_velocity(np.abs(d[:, 2]), r, self.params)
        lower = np.where(j_above, i, j)
        if airborne is not None:
            w *= airborne[np.where(j_above, j, i)]
        out[:, 2] += np.bincount(lower, w, minlength=pos.shape[0])

    def velocity(self, t: float, pos: F64, airborne: NDArray[np.bool_] | None = None) -> F64:
        """Downwash air velocity (N, 3) m/s at time t; only airborne drones make a wake."""
        out = np.zeros_like(pos, dtype=np.float64)
        self.add_to(out, t, pos, airborne)
        return out
