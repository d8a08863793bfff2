"""Dense sampling of a compiled show for the admission rules.

Uses the compiled show's own evaluator (:meth:`CompiledShow.sample`: leader plus
rotated, morphing body offsets, rotation applied with batched ``matmul``), so the
admission sees exactly the states the controller is given. Only the acceleration
magnitude is formed from the acceleration vectors. Local frame x north, y east,
z up; m, m/s, m/s².
"""

from __future__ import annotations

import numpy as np

from shared.frames import F64
from shared.show.evaluate import CompiledShow

__all__ = ["norm3", "sample_pos_vel"]


def norm3(v: F64) -> F64:
    """Euclidean norm over the last axis (size 3): faster than ``np.linalg.norm`` for that."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out: F64 = np.sqrt(x * x + y * y + z * z)
    return out


def sample_pos_vel(cs: CompiledShow, ts: F64) -> tuple[F64, F64, F64]:
    """Positions, velocities (T, N, 3) and analytic acceleration magnitudes (T, N) at ts (T,)."""
    s = cs.sample(ts)
    return s.pos, s.vel, norm3(s.acc)
