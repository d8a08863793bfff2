"""A show's reference as a control loop samples it: on a grid, interpolated, floored.

:class:`ReferenceBlocks` evaluates the show once per block of ticks (one vectorised
evaluation) and interpolates linearly in between; :func:`floor_reference` holds a plan
above the air floor while the drone is airborne. Pure: no clock read, no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from shared.control.types import Reference
from shared.frames import F64
from shared.show.evaluate import CompiledShow

__all__ = [
    "AIR_FLOOR_ACCEL",
    "AIR_FLOOR_BLEND_M",
    "AIR_FLOOR_M",
    "ReferenceBlocks",
    "floor_reference",
    "join_width",
]

AIR_FLOOR_M = 1.5  # reference altitude floor while airborne in the show [m]
AIR_FLOOR_BLEND_M = 1.5  # the plan joins the floor within ± this at most [m]
AIR_FLOOR_ACCEL = 3.0  # vertical acceleration the floor join asks at most [m/s²]


class ReferenceBlocks:
    """The show's reference sampled ahead on a grid (one vectorised evaluation per block)
    and linearly interpolated in between: per tick this costs a few array ops instead of
    a full show evaluation. With a 20 ms grid the interpolation error is below
    h²/8 · |a| (0.2 mm at 4 m/s²). ``block`` 0 evaluates the show exactly every call.

    ``step_s`` is the grid step [s of show time], ``block`` the grid points per block.
    The agent asks :meth:`at` for its tick's time; a fixed-step simulation asks
    :meth:`at_step` for grid point k, which is the grid sample itself (no interpolation):
    both fly the one reference, sampled once per block.
    """

    def __init__(self, cs: CompiledShow, step_s: float, block: int) -> None:
        self.cs, self.h, self.block = cs, step_s, block
        self.t0 = math.inf
        self.k0 = -1  # the block's first grid point (t0 = k0 · step_s)
        self._arrays: tuple[F64, ...] = ()  # the block's samples, (rows, N, 3) each
        self._rows = 0
        self._flat: F64 = np.zeros((0, 0))
        self._parts: list[tuple[int, int, tuple[int, ...]]] = []

    def at(self, t: float) -> Reference:
        """The reference at show time ``t`` [s] (arrays (N, 3), the show's rows)."""
        if self.block <= 0:
            return self.cs.reference(t)
        h = self.h
        x = (t - self.t0) / h
        if not 0.0 <= x < self.block:
            self._refill(math.floor(t / h))
            x = (t - self.t0) / h
        i = min(int(x), self.block - 1)
        f = x - i
        g = 1.0 - f
        if self._flat.shape[0] != self._rows:
            self._stack()
        flat = self._flat
        row = flat[i] * g + flat[i + 1] * f
        parts = [row[a:b].reshape(shape) for a, b, shape in self._parts]
        return Reference(*parts)

    def at_step(self, k: int) -> Reference:
        """The reference at grid point ``k`` >= 0 (show time k · step_s, held at the show's
        end after it), exactly as sampled: arrays (N, 3), views valid until the next call
        that starts a new block."""
        m = k - self.k0
        if not 0 <= m < self._rows - 1:  # the last row starts the next block
            self._refill(k)
            m = 0
        return Reference(*(a[m] for a in self._arrays))

    def _refill(self, k0: int) -> None:
        """Sample grid points k0 .. k0 + block (one past the block, for interpolation)."""
        h = self.h
        self.k0 = k0
        self.t0 = k0 * h
        ts = np.minimum((k0 + np.arange(max(self.block, 1) + 1)) * h, self.cs.duration)
        sm = self.cs.sample(ts)
        self._arrays = (
            sm.pos, sm.vel, sm.acc, sm.leader.pos, sm.leader.vel, sm.offset, sm.offset_vel,
        )  # fmt: skip
        self._rows = len(ts)
        self._flat = np.zeros((0, 0))  # stacked on the first interpolation in the block

    def _stack(self) -> None:
        """The block's arrays side by side, one row per grid point (what :meth:`at`
        interpolates with one array expression; :meth:`at_step` needs no copy)."""
        rows = self._rows
        self._flat = np.concatenate([a.reshape(rows, -1) for a in self._arrays], axis=1)
        self._parts = []
        start = 0
        for a in self._arrays:
            size = a[0].size
            self._parts.append((start, start + size, tuple(a.shape[1:])))
            start += size


def join_width(vz: F64, blend_m: float, accel: float) -> F64:
    """Half-width w [m] of the floor join for a plan climbing or sinking at ``vz`` [m/s]:
    the join asks v²/(2w) of the vertical acceleration, at most ``accel`` [m/s²]."""
    w: F64 = np.clip(vz * vz / (2.0 * accel), 0.2, blend_m)
    return w


def floor_reference(
    ref: Reference,
    floor: float = AIR_FLOOR_M,
    blend_m: float = AIR_FLOOR_BLEND_M,
    accel: float = AIR_FLOOR_ACCEL,
) -> Reference:
    """The plan held at ``floor`` [m] while it is below it, joined C¹ and without a step
    in velocity: within ±w of the floor (w from :func:`join_width`) the height is
    floor + (z − floor + w)²/(4w), so the drone leaves the floor before the plan reaches
    it and meets it at floor + w with the plan's own climb rate (a hard clamp hovers
    still, then lags a plan climbing through at 2.6 m/s by 57 cm and overshoots by 48 cm).
    ``ref`` is returned as it is where no row is near the floor."""
    # The join is at most blend_m wide: above that nothing is floored.
    if ref.pos[:, 2].min(initial=math.inf) >= floor + blend_m:
        return ref
    near = ref.pos[:, 2] < floor + join_width(ref.vel[:, 2], blend_m, accel).max(initial=0.0)
    if not near.any():
        return ref
    pos = ref.pos.copy()
    vel = ref.vel.copy()
    z, vz = pos[:, 2], vel[:, 2]
    w = join_width(vz, blend_m, accel)
    low = z < floor - w
    mid = ~low & (z < floor + w)
    u = (z[mid] - floor + w[mid]) / (2.0 * w[mid])  # 0 at floor - w, 1 at floor + w
    pos[mid, 2] = floor + w[mid] * u * u
    vel[mid, 2] = vz[mid] * u
    pos[low, 2] = floor
    vel[low, 2] = 0.0
    return Reference(pos, vel, ref.acc, ref.leader_pos, ref.leader_vel, ref.offset, ref.offset_vel)
