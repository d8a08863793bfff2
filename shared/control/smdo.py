"""Sliding-mode disturbance observer (super-twisting), vectorised over drones and channels.

For each channel with measured state x, known model rate f and lumped
disturbance ω (the design paper, §4)::

    dx̂/dt = f + υ,   υ = -λ1 |x̂ - x|^½ φ(x̂ - x) + ω̂,   dω̂/dt = -λ2 φ(x̂ - x)

(the paper writes the last as -λ2 sgn(ω̂ - υ); since ω̂ - υ = λ1|e|^½ φ(e) the
sign is that of e = x̂ - x). φ is sgn, sat(e/δ) or tanh(e/δ) with a boundary
layer δ to stop chattering; with sat/tanh the |e|^½ is held at δ^½ inside the
layer, so that there the observer is linear with damping ζ = λ1/(2√λ2) ≈ 0.7
(λ1 = 1.5√L, λ2 = 1.1L) instead of none at small errors. Discretised with a
fixed explicit step at the control rate. Channels flagged as angles use wrapped
errors. A channel can be frozen per drone (e.g. γ, χ near hover): x̂ tracks x and ω̂ is held.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from shared.control.gains import ObserverFn
from shared.frames import F64, wrap_angle

__all__ = ["SuperTwistingObserver", "switching"]


def switching(e: F64, fn: ObserverFn, boundary: float | F64, out: F64 | None = None) -> F64:
    """φ(e): the discontinuous sgn or a continuous approximation of it (into ``out`` if given).

    ``boundary`` is δ, a scalar or one per channel (C,) broadcast over e (N, C)."""
    if fn == "sgn":
        return np.sign(e, out=out)
    r: F64 = np.divide(e, boundary, out=out)
    if fn == "sat":
        np.maximum(r, -1.0, out=r)
        return np.minimum(r, 1.0, out=r)
    return np.tanh(r, out=r)


class SuperTwistingObserver:
    """A bank of super-twisting observers, shape (N, C).

    ``lambda1``/``lambda2`` are per channel (C,); ``angle`` marks wrapped channels.
    ``estimate`` and ``x_hat`` are updated in place.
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
        self._wrapped = bool(self.angle.any())
        self._neg_l1 = -self.lambda1
        self._dt_l2: tuple[float, F64] = (0.0, np.zeros(c))
        self._dt_layer: tuple[float, F64] = (0.0, np.zeros(c))
        self.x_hat = np.zeros((n, c))
        self.estimate = np.zeros((n, c))
        self._upsilon = np.zeros((n, c))

    def reset(self, x: F64, estimate: F64 | None = None) -> None:
        """Start from the measurement with a zero (or given) disturbance estimate."""
        self.x_hat = np.array(x, dtype=np.float64, copy=True, order="K")
        self.estimate = (
            np.zeros_like(self.x_hat) if estimate is None else np.array(estimate, dtype=np.float64)
        )
        self._upsilon = np.zeros_like(self.x_hat)

    def correct(self, x: F64, dt: float, frozen: NDArray[np.bool_] | None = None) -> F64:
        """Compare with the measurement x (N, C) at step k; update and return ω̂ (N, C).

        Call :meth:`predict` with the model rate over [k, k+1] (i.e. with the
        command computed from this estimate) before the next ``correct``.
        The returned array is ``self.estimate``, which the next step updates in place.
        """
        e = self.x_hat - x
        if self._wrapped:
            e = np.where(self.angle, wrap_angle(e), e)
        layer = self._layer(dt)
        phi = switching(e, self.fn, layer)
        # υ = −λ1 max(|e|, δ)^½ φ(e) + ω̂ ;  ω̂ ← ω̂ − dt λ2 φ(e). Inside the layer the
        # correction is linear, −λ1 e/√δ (with |e|^½ its gain, and so the observer's
        # damping, vanished at small errors: an undamped ~2 Hz loop that a sample or
        # two of measurement delay turned into a limit cycle); outside it is the STA's.
        ups = np.abs(e, out=e)
        if self.fn != "sgn":
            np.maximum(ups, layer, out=ups)
        np.sqrt(ups, out=ups)
        ups *= self._neg_l1
        ups *= phi
        est = self.estimate
        ups += est
        phi *= self._scaled_l2(dt)
        if frozen is not None and np.count_nonzero(frozen):
            np.copyto(self.x_hat, x, where=frozen)
            np.copyto(ups, 0.0, where=frozen)
            np.copyto(phi, 0.0, where=frozen)
        est -= phi
        self._upsilon = ups
        return est

    def _layer(self, dt: float) -> F64:
        """The boundary layer δ per channel at step dt: at least ``boundary``, and wide
        enough that the explicit step does not chatter. Inside the layer the correction
        λ1·e/√δ has slope λ1/√δ (1/s; it was up to 1.5·λ1/√δ with λ1|e|^½·e/δ there,
        the bound keeps that margin); an explicit step is monotone while slope·dt ≤ 1,
        i.e. δ ≥ (1.5·λ1·dt)² with the margin. At the default 50 Hz that is
        below the default δ on every channel (0.016 m/s on the velocity channels), so
        nothing changes there; at 10 Hz the velocity channels' δ becomes 0.4 m/s instead of
        an observer that rang at ~0.6 m/s² per step (commands to 2× max_accel at 5 Hz)."""
        d, v = self._dt_layer
        if d != dt:
            r = 1.5 * self.lambda1 * dt
            v = np.maximum(self.boundary, r * r)
            self._dt_layer = (dt, v)
        return v

    def _scaled_l2(self, dt: float) -> F64:
        d, v = self._dt_l2
        if d != dt:
            v = dt * self.lambda2
            self._dt_l2 = (dt, v)
        return v

    def predict(self, f: F64, dt: float) -> None:
        """Propagate x̂ over one step with the model rate f (N, C)."""
        step = f + self._upsilon
        step *= dt
        self.x_hat += step
        if self._wrapped:
            self.x_hat = np.where(self.angle, wrap_angle(self.x_hat), self.x_hat)

    def update(self, x: F64, f: F64, dt: float, frozen: NDArray[np.bool_] | None = None) -> F64:
        """``correct`` then ``predict`` with a rate f already known at step k."""
        est = self.correct(x, dt, frozen)
        self.predict(f, dt)
        return est
