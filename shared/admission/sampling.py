"""Fast dense sampling of a compiled show for the admission rules.

Same maths as :meth:`shared.show.evaluate.CompiledShow.sample` (leader plus
rotated, morphing body offsets), but the rotation is applied with batched
``matmul`` instead of ``einsum`` (about 5× faster for 1 000 drones) and only
position and velocity are formed; acceleration is the mean over a window (see
:mod:`shared.admission.kinematics`). Local frame x north, y east, z up; m, m/s.
"""

from __future__ import annotations

import numpy as np

from shared.frames import F64, rotation_and_derivatives
from shared.show.evaluate import CompiledShow

__all__ = ["sample_pos_vel"]


def sample_pos_vel(cs: CompiledShow, ts: F64) -> tuple[F64, F64, F64]:
    """Positions, velocities (T, N, 3) and analytic acceleration magnitudes (T, N) at ts (T,)."""
    ld = cs.leader(ts)
    # The offsets interpolant is the compiled show's own; reading it keeps both samplers equal.
    pb, pbd, pbdd, _ = cs._offsets(ts)
    T, Td, Tdd = rotation_and_derivatives(
        ld.chi, ld.gamma, ld.chi_rate, ld.gamma_rate, ld.chi_acc, ld.gamma_acc
    )
    Tt, Tdt, Tddt = (np.swapaxes(m, -1, -2) for m in (T, Td, Tdd))
    pos = ld.pos[:, None, :] + np.matmul(pb, Tt)
    vel = ld.vel[:, None, :] + np.matmul(pb, Tdt) + np.matmul(pbd, Tt)
    acc = ld.acc[:, None, :] + np.matmul(pb, Tddt) + 2.0 * np.matmul(pbd, Tdt) + np.matmul(pbdd, Tt)
    amag: F64 = np.sqrt(np.einsum("tnk,tnk->tn", acc, acc))
    return pos, vel, amag
