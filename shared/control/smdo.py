"""Sliding-mode disturbance observer (super-twisting), vectorised over drones and channels.

For each channel with measured state x, known model rate f and lumped
disturbance ω (the design paper, §4)::

    dx̂/dt = f + υ,   υ = -λ1 |x̂ - x|^½ φ(x̂ - x) + ω̂,   dω̂/dt = -λ2 φ(x̂ - x)

(the paper writes the last as -λ2 sgn(ω̂ - υ); since ω̂ - υ = λ1|e|^½ φ(e) the
sign is that of e = x̂ - x). φ is sgn, sat(e/δ) or tanh(e/δ) with a boundary
layer δ to stop chattering. Discretised with a fixed explicit step at the
control rate. Channels flagged as angles use wrapped errors. A channel can be
frozen per drone (e.g. γ, χ near hover): x̂ tracks x and ω̂ is held.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from shared.control.gains import ObserverFn
from shared.frames import F64, wrap_angle

__all__ = ["SuperTwistingObserver", "switching"]


def switching(e: F64, fn: ObserverFn, boundary: float) -> F64:
    """φ(e): the discontinuous sgn or a continuous approximation of it."""
    if fn == "sgn":
        return np.sign(e)
    if fn == "sat":
        return np.clip(e / boundary, -1.0, 1.0)
    return np.tanh(e / boundary)


class SuperTwistingObserver:
    """A bank of super-twisting observers, shape (N, C).

    ``lambda1``/``lambda2`` are per channel (C,); ``angle`` marks wrapped channels.
    """

    def __init__(
        self,
        n: int,
        lambda1: F64,
        lambda2: F64,
        *,
        fn: ObserverFn = "sat",
        boundary: float = 0.02,
        angle: NDArray[np.bool_] | None = None,
    ) -> None:
        self.lambda1 = np.asarray(lambda1, dtype=np.float64)
        self.lambda2 = np.asarray(lambda2, dtype=np.float64)
        c = self.lambda1.shape[0]
        self.fn: ObserverFn = fn
        self.boundary = boundary
        self.angle = np.zeros(c, dtype=bool) if angle is None else np.asarray(angle, dtype=bool)
        self.x_hat = np.zeros((n, c))
        self.estimate = np.zeros((n, c))
        self._upsilon = np.zeros((n, c))

    def reset(self, x: F64, estimate: F64 | None = None) -> None:
        """Start from the measurement with a zero (or given) disturbance estimate."""
        self.x_hat = np.array(x, dtype=np.float64, copy=True)
        self.estimate = (
            np.zeros_like(self.x_hat) if estimate is None else np.array(estimate, dtype=np.float64)
        )
        self._upsilon = np.zeros_like(self.x_hat)

    def correct(self, x: F64, dt: float, frozen: NDArray[np.bool_] | None = None) -> F64:
        """Compare with the measurement x (N, C) at step k; update and return ω̂ (N, C).

        Call :meth:`predict` with the model rate over [k, k+1] (i.e. with the
        command computed from this estimate) before the next ``correct``.
        """
        e = self.x_hat - x
        if self.angle.any():
            e = np.where(self.angle, wrap_angle(e), e)
        phi = switching(e, self.fn, self.boundary)
        self._upsilon = -self.lambda1 * np.sqrt(np.abs(e)) * phi + self.estimate
        est = self.estimate - dt * self.lambda2 * phi
        if frozen is not None:
            self.x_hat = np.where(frozen, x, self.x_hat)
            self._upsilon = np.where(frozen, 0.0, self._upsilon)
            est = np.where(frozen, self.estimate, est)
        self.estimate = est
        return est

    def predict(self, f: F64, dt: float) -> None:
        """Propagate x̂ over one step with the model rate f (N, C)."""
        x_hat = self.x_hat + dt * (f + self._upsilon)
        if self.angle.any():
            x_hat = np.where(self.angle, wrap_angle(x_hat), x_hat)
        self.x_hat = x_hat

    def update(self, x: F64, f: F64, dt: float, frozen: NDArray[np.bool_] | None = None) -> F64:
        """``correct`` then ``predict`` with a rate f already known at step k."""
        est = self.correct(x, dt, frozen)
        self.predict(f, dt)
        return est
