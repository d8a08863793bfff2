"""Keyframe interpolants with analytic time derivatives, vectorised over time.

Each interpolant maps times ``t`` (scalar or shaped (T,)) to values shaped
``t.shape + value_shape`` together with their first three time derivatives.
Outside the keyframe range values hold the end keyframes and derivatives are 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from shared.frames import F64

__all__ = ["Interpolant", "Linear", "MinJerk", "Spline", "Step", "make_interpolant"]

Derivs = tuple[F64, F64, F64, F64]


def _constant(value: F64, t: F64) -> Derivs:
    """A single keyframe: the value everywhere, derivatives 0."""
    v = np.broadcast_to(value, t.shape + value.shape).copy()
    z = np.zeros_like(v)
    return v, z, z.copy(), z.copy()


def _expand(a: F64, ndim: int) -> F64:
    return a.reshape(a.shape + (1,) * ndim)


@dataclass(frozen=True)
class _Piecewise:
    times: F64  # (K,)
    values: F64  # (K, ...)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_diff", np.diff(self.values, axis=0))

    def steady_until(self, t: float) -> float:
        """The latest time (s) up to which the value stays what it is at ``t``: the end of
        the run of equal keyframes around t (``inf`` past the last), ``t`` itself where
        the value is changing. Lets a caller skip evaluations that cannot change anything."""
        return _steady_until(self.times, self.values, t, hold_segments=False)

    def _locate(self, t: F64) -> tuple[np.ndarray, F64, F64, np.ndarray]:
        k = len(self.times)
        idx = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, max(k - 2, 0))
        t0 = self.times[idx]
        h = self.times[np.minimum(idx + 1, k - 1)] - t0
        h = np.where(h > 0, h, 1.0)
        inside = (t >= self.times[0]) & (t < self.times[-1])
        tau = np.clip((t - t0) / h, 0.0, 1.0)
        return idx, tau, h, inside


class MinJerk(_Piecewise):
    """Minimum-jerk quintic between keyframes: zero velocity and acceleration at each."""

    def __call__(self, t: F64 | float) -> Derivs:
        tt = np.asarray(t, dtype=np.float64)
        vshape = self.values.shape[1:]
        if len(self.times) == 1:
            return _constant(self.values[0], tt)
        idx, tau, h, inside = self._locate(tt)
        t2 = tau * tau
        s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
        s1 = 30.0 * t2 * (1.0 - tau) ** 2 / h
        s2 = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (h * h)
        s3 = np.where(inside, (60.0 - 360.0 * tau + 360.0 * t2) / (h * h * h), 0.0)
        d = self._diff[idx]  # type: ignore[attr-defined]
        a = self.values[idx]
        nd = len(vshape)
        return (
            a + d * _expand(s, nd),
            d * _expand(s1, nd),
            d * _expand(s2, nd),
            d * _expand(s3, nd),
        )


class Linear(_Piecewise):
    """Piecewise linear (velocity piecewise constant, acceleration 0)."""

    def __call__(self, t: F64 | float) -> Derivs:
        tt = np.asarray(t, dtype=np.float64)
        vshape = self.values.shape[1:]
        if len(self.times) == 1:
            return _constant(self.values[0], tt)
        idx, tau, h, inside = self._locate(tt)
        d = self._diff[idx]  # type: ignore[attr-defined]
        nd = len(vshape)
        val = self.values[idx] + d * _expand(tau, nd)
        vel = d * _expand(np.where(inside, 1.0 / h, 0.0), nd)
        z = np.zeros_like(val)
        return val, vel, z, z.copy()


class Step(_Piecewise):
    """Hold each keyframe until the next (derivatives 0)."""

    def steady_until(self, t: float) -> float:
        """As for the other interpolants; here every segment holds its keyframe."""
        return _steady_until(self.times, self.values, t, hold_segments=True)

    def __call__(self, t: F64 | float) -> Derivs:
        tt = np.asarray(t, dtype=np.float64)
        idx = np.clip(np.searchsorted(self.times, tt, side="right") - 1, 0, len(self.times) - 1)
        val = self.values[idx]
        z = np.zeros_like(val)
        return val, z, z.copy(), z.copy()


def _steady_until(times: F64, values: F64, t: float, *, hold_segments: bool) -> float:
    """See ``_Piecewise.steady_until``. ``hold_segments``: each segment holds its first
    keyframe (step); else a segment moves between its two keyframes and is steady only
    where they are equal. Before the first keyframe the value is the first keyframe's."""
    k = len(times)
    if k <= 1 or t >= times[-1]:
        return math.inf
    i = 0 if t < times[0] else int(np.searchsorted(times, t, side="right")) - 1
    if t >= times[0] and not hold_segments and not np.array_equal(values[i], values[i + 1]):
        return t
    j = i  # values[i..j] all equal: the value at t holds while they do
    while j < k - 1 and np.array_equal(values[j], values[j + 1]):
        j += 1
    if j == k - 1:
        return math.inf  # the run reaches the last keyframe, which holds for ever after
    return float(times[j + 1] if hold_segments else times[j])


@dataclass(frozen=True)
class Spline:
    """C²-continuous cubic spline through the keyframes, clamped (at rest) at both ends."""

    times: F64
    values: F64

    def __post_init__(self) -> None:
        if len(self.times) >= 2:
            cs = CubicSpline(self.times, self.values, axis=0, bc_type="clamped")
            object.__setattr__(self, "_cs", cs)

    def steady_until(self, t: float) -> float:
        """As for the other interpolants; a spline moves even between equal keyframes."""
        return math.inf if len(self.times) <= 1 or t >= self.times[-1] else t

    def __call__(self, t: F64 | float) -> Derivs:
        tt = np.asarray(t, dtype=np.float64)
        vshape = self.values.shape[1:]
        if len(self.times) == 1:
            return _constant(self.values[0], tt)
        cs = self._cs  # type: ignore[attr-defined]
        tc = np.clip(tt, self.times[0], self.times[-1])
        inside = _expand(
            ((tt >= self.times[0]) & (tt <= self.times[-1])).astype(float), len(vshape)
        )
        return (
            np.asarray(cs(tc)),
            np.asarray(cs(tc, 1)) * inside,
            np.asarray(cs(tc, 2)) * inside,
            np.asarray(cs(tc, 3)) * inside,
        )


Interpolant = MinJerk | Linear | Step | Spline


def make_interpolant(kind: str, times: F64, values: F64) -> Interpolant:
    """``smooth`` (min-jerk), ``linear``, ``step`` or ``spline``."""
    t = np.asarray(times, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if kind == "smooth":
        return MinJerk(t, v)
    if kind == "linear":
        return Linear(t, v)
    if kind == "step":
        return Step(t, v)
    if kind == "spline":
        return Spline(t, v)
    raise ValueError(f"unknown interpolation {kind!r}")
