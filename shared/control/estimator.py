"""Position estimator: velocity propagation at the loop rate, delayed position fixes fused.

Arrays (N, 3), local frame (x north, y east, z up), m, m/s, s; one code path for one
drone (the agent, N = 1) and the fleet (the rehearsal). Pure numpy: times are passed in,
no clock is read.

What it is for. A controller that differentiates or feeds back a raw position fix sees
its noise, its sample-and-hold (a 10 Hz fix is a staircase at 50 Hz) and its latency
(80 ms of latency is 8 cm at 1 m/s). The autopilot's own velocity arrives every control
period and nearly current; integrated, it gives a smooth position at the loop rate whose
only defect is drift, and the fixes, compared at their own sample time, take the drift
out.

Model, per drone and per axis (the axes are independent)::

    v_m(t) = ẋ(t) + b(t) + n_v     measured velocity: truth + a slowly wandering bias
                                    + white noise (σ_v per sample, samples every T_v)
    ḃ      = w_b                    the bias a random walk (rate q_b, m/s per √s)
    p_k    = x(t_k) + n_p           a fix sampled at t_k (white σ_p), delivered later

The estimate (x̂, b̂) is propagated at every loop step t0 → t1 with the trapezoid rule,
``x̂ += ½(v_m(t0) + v_m(t1))·(t1 − t0) − b̂·(t1 − t0)``, and the velocity estimate is
``v_m − b̂``. The error e = (x − x̂, b − b̂) then obeys ė_x = −e_b − n_v, ė_b = w_b: over a
fix period T, Φ = [[1, −T], [0, 1]] and

    Q = [[S_v·T + q_b²·T³/3, −q_b²·T²/2], [−q_b²·T²/2, q_b²·T]],   S_v = σ_v²·T_v

(white samples held for T_v integrate to a random walk of intensity σ_v²·T_v),
R = σ_p², H = [1, 0]. The gain K = (K_x, K_b) is the steady-state Kalman gain of that
discrete model (the Riccati recursion iterated to convergence once, at construction);
without a bias state (q_b = 0) it is the scalar closed form P⁻ = Q/2 + √(Q²/4 + Q·R),
K_x = P⁻ / (P⁻ + R). A correlated fix error (a GNSS bias wandering over a minute) is
not in R: no filter on these measurements can tell it from the position, so it passes
into the estimate as a floor, and counting it as noise would only slow the filter.

Latency. A fix sampled at t_k is compared with the estimate *at t_k*, read from a ring
buffer of the propagated states (linear interpolation between the two around t_k):
ν = p_k − x̂(t_k). The Kalman update at t_k is δx = K_x·ν, δb = K_b·ν; the model being
linear and the velocity samples since t_k the same, propagating the corrected state from
t_k to now gives the current estimate plus Φ(now − t_k)·δ, so the current estimate takes
``x̂ += δx − δb·(now − t_k)``, ``b̂ += δb`` with no re-propagation. The buffer must also
see the corrections made after its entries were stored (else the next fix, compared with
an uncorrected past state, would be corrected twice): a correction is affine in time,
(δx + δb·t_k) − δb·t, so the estimator accumulates A += δx + δb·t_k, B −= δb and stores
y = x̂ − A − B·t; an entry's corrected state is y + A + B·t whenever it is read.

A fix is fused once: one whose sample time is not later than the last one fused for
that drone (a held sample, repeated at the loop rate until the next fix) is ignored, and
so is a row with a non-finite value (no fix for that drone).

Velocity latency. The estimate runs at the velocity samples' own times (each
:meth:`Estimator.propagate` is given its sample's time), so a late velocity shifts the
estimate's time, not its accuracy; :meth:`Estimator.predict` carries it to the loop time
at the estimated velocity, an extrapolation error a·τ_v²/2 in an acceleration a (0.2 mm
for 2 m/s² and 20 ms), where taking the sample as current would lag a·τ_v (4 cm/s) and
leave the fixes to take that out.

Assumptions and limits. A fix older than the
buffer (``max_latency_s``) is compared with the oldest stored state, its latency then
only partly compensated. Fixes must come in order of sample time per drone. There is no
outlier gate: a jump in the fixes is followed at the filter's time constant, T / K_x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.frames import F64
from shared.sensors import SensorSpec

__all__ = ["Estimator", "EstimatorParams", "steady_state_gain"]

Axes = tuple[float, float, float]


def steady_state_gain(
    period: float, fix_sigma: float, vel_psd: float, bias_rate: float = 0.0
) -> tuple[float, float]:
    """(K_x, K_b) of the model in the module docstring for one axis.

    ``period`` s between fixes, ``fix_sigma`` m white σ of a fix, ``vel_psd`` m²/s the
    intensity S_v of the velocity noise's random walk, ``bias_rate`` m/s per √s (0: no
    bias state, K_b = 0). A perfect fix (σ = 0) gives K_x = 1 (the fix is taken as is)
    and no bias gain.
    """
    r = fix_sigma * fix_sigma
    q = vel_psd * period
    if r <= 0.0:
        return 1.0, 0.0
    if bias_rate <= 0.0:
        if q <= 0.0:
            return 0.0, 0.0
        p = 0.5 * q + math.sqrt(0.25 * q * q + q * r)
        return p / (p + r), 0.0
    qb = bias_rate * bias_rate
    phi = np.array([[1.0, -period], [0.0, 1.0]])
    qm = np.array(
        [
            [q + qb * period**3 / 3.0, -qb * period**2 / 2.0],
            [-qb * period**2 / 2.0, qb * period],
        ]
    )
    # The filter's Riccati equation P = ΦPΦᵀ − ΦPHᵀ(HPHᵀ + R)⁻¹HPΦᵀ + Q (P the prior),
    # solved by structured doubling (quadratic convergence; plain iteration of the
    # recursion crawls, and loses precision, when the bias is nearly constant).
    a_k, g_k, h_k = phi.T.copy(), np.array([[1.0 / r, 0.0], [0.0, 0.0]]), qm
    eye = np.eye(2)
    for _ in range(200):
        w = np.linalg.inv(eye + g_k @ h_k)
        a_next = a_k @ w @ a_k
        g_k = g_k + a_k @ w @ g_k @ a_k.T
        h_next = h_k + a_k.T @ h_k @ w @ a_k
        done = bool(np.all(np.abs(h_next - h_k) <= 1e-15 + 1e-12 * np.abs(h_next)))
        a_k, h_k = a_next, 0.5 * (h_next + h_next.T)
        if done:
            break
    k = h_k[:, 0] / (h_k[0, 0] + r)
    return float(k[0]), float(k[1])


@dataclass(frozen=True)
class EstimatorParams:
    """Noise figures and timing the constant gains are chosen from.

    ``dt`` s: the loop period (one buffer entry per :meth:`Estimator.propagate`);
    ``fix_period`` s between fixes (``dt`` where each step brings one); ``fix_sigma`` m,
    the white σ of a fix per axis (x, y, z); ``vel_sigma`` m/s, the white σ of a velocity
    sample per axis, samples ``vel_period`` s apart (None: ``dt``); ``bias_rate`` m/s per
    √s, random-walk rate of a velocity bias to estimate (0: none, the velocity is taken
    as unbiased); ``max_latency_s`` s, the oldest fix (sample time before the latest
    velocity sample's) compared at its own time: the fix's latency less the velocity's,
    plus a fix period, at the least; ``min_vel_sigma`` m/s, the velocity σ the gains assume
    at the least, so that the propagation's own errors (sampling, integration, a small
    unmodelled bias) are always taken out by the fixes (a perfect velocity would make
    the gain 0: fixes ignored).
    """

    dt: float
    fix_period: float
    fix_sigma: Axes
    vel_sigma: Axes
    vel_period: float | None = None
    bias_rate: float = 0.0
    max_latency_s: float = 0.5
    min_vel_sigma: float = 0.005

    def __post_init__(self) -> None:
        vals = (self.dt, self.fix_period, *self.fix_sigma, *self.vel_sigma, self.bias_rate)
        if not all(math.isfinite(v) for v in vals) or self.dt <= 0 or self.fix_period <= 0:
            raise ValueError("dt and fix_period must be positive, every figure finite")
        if min(*self.fix_sigma, *self.vel_sigma, self.bias_rate) < 0:
            raise ValueError("noise figures must be non-negative")
        if not 0.0 <= self.max_latency_s < math.inf:
            raise ValueError("max_latency_s must be finite and non-negative")

    @staticmethod
    def for_sensor(spec: SensorSpec, dt: float) -> EstimatorParams | None:
        """The figures of ``spec`` (:mod:`shared.sensors`) for a loop of period ``dt`` s;
        None for a perfect sensor (no estimator: the measurement is the truth).

        No velocity-bias state: a bias estimate would only carry fix noise into the
        velocity where the velocity (an autopilot's EKF output) has no bias to speak of."""
        if spec == SensorSpec():
            return None
        fix_period = max(dt, 1.0 / spec.rate_hz) if spec.rate_hz > 0 else dt
        vel_period = max(dt, 1.0 / spec.vel_rate) if spec.vel_rate > 0 else dt
        w, v = spec.white_axes, spec.vel_axes
        return EstimatorParams(
            dt=dt,
            fix_period=fix_period,
            fix_sigma=(float(w[0]), float(w[1]), float(w[2])),
            vel_sigma=(float(v[0]), float(v[1]), float(v[2])),
            vel_period=vel_period,
            max_latency_s=max(0.0, spec.latency_s - spec.vel_latency) + fix_period + 2 * dt,
        )

    def gains(self) -> tuple[F64, F64]:
        """(K_x, K_b), each (3,): the per-fix gains of the position and the velocity bias."""
        tv = self.dt if self.vel_period is None else max(self.vel_period, self.dt)
        kx, kb = np.zeros(3), np.zeros(3)
        for a in range(3):
            s = max(self.vel_sigma[a], self.min_vel_sigma)
            kx[a], kb[a] = steady_state_gain(
                self.fix_period, self.fix_sigma[a], s * s * tv, self.bias_rate
            )
        return kx, kb


class Estimator:
    """Position (and velocity-bias) estimate of N drones; see the module docstring.

    Per control period: :meth:`propagate` with the latest velocity sample and its sample
    time, then :meth:`fuse` with the latest fix and its sample time (held samples are
    skipped); :attr:`estimate` is then the (position, velocity) at the velocity's time,
    :meth:`predict` the same carried to the loop time. :meth:`update` does the four.
    """

    def __init__(self, n: int, params: EstimatorParams) -> None:
        self.n = n
        self.params = params
        self.k_pos, self.k_bias = params.gains()
        self._len = math.ceil(params.max_latency_s / params.dt + 1e-9) + 2
        self._times = np.full(self._len, -math.inf)
        self._ys = np.zeros((self._len, n, 3))
        self._head = -1  # index of the newest entry
        self._pos = np.zeros((n, 3))
        self._vel_m = np.zeros((n, 3))  # the last measured velocity
        self._bias = np.zeros((n, 3))
        self._a = np.zeros((n, 3))  # accumulated corrections: A + B·t (module docstring)
        self._b = np.zeros((n, 3))
        self._last_fix = np.full(n, -math.inf)
        self._t = math.nan
        self._rows = np.arange(n)

    @property
    def t(self) -> float:
        """Time (s) of the current estimate; NaN before :meth:`reset`."""
        return self._t

    @property
    def bias(self) -> F64:
        """Estimated velocity bias b̂ (N, 3) m/s (a copy): measured − estimated velocity."""
        return self._bias.copy()

    @property
    def estimate(self) -> tuple[F64, F64]:
        """(position (N, 3) m, velocity (N, 3) m/s) at :attr:`t`, fresh column-major arrays."""
        pos = np.array(self._pos, order="F")
        vel = np.subtract(self._vel_m, self._bias, order="F")
        return pos, vel

    def reset(self, pos: F64, vel: F64, t: float) -> None:
        """Start from position ``pos`` and measured velocity ``vel`` (N, 3) at time ``t`` s:
        no bias, an empty history (fixes sampled before ``t`` are not fused)."""
        self._pos = np.array(pos, dtype=np.float64, copy=True).reshape(self.n, 3)
        self._vel_m = np.array(vel, dtype=np.float64, copy=True).reshape(self.n, 3)
        self._bias = np.zeros((self.n, 3))
        self._a = np.zeros((self.n, 3))
        self._b = np.zeros((self.n, 3))
        self._times.fill(-math.inf)
        self._head = -1
        self._last_fix = np.full(self.n, float(t))
        self._t = float(t)
        self._store()

    def propagate(self, vel: F64, t: float) -> None:
        """Advance the estimate to time ``t`` s with the velocity ``vel`` (N, 3) m/s sampled
        at ``t`` (trapezoid rule from the previous sample). A sample at the time of the
        last one (a held sample, repeated at the loop rate) changes nothing."""
        if math.isnan(self._t):
            raise ValueError("propagate before reset")
        h = float(t) - self._t
        if h < 0.0:
            raise ValueError(f"time went backwards: {t} s after {self._t} s")
        if h == 0.0:
            return
        v = np.asarray(vel, dtype=np.float64).reshape(self.n, 3)
        step = self._vel_m + v
        step *= 0.5 * h
        step -= self._bias * h
        self._pos += step
        self._vel_m = np.array(v, copy=True)
        self._t = float(t)
        self._store()

    def predict(self, t: float) -> tuple[F64, F64]:
        """(position (N, 3) m, velocity (N, 3) m/s) carried from :attr:`t` to ``t`` s at the
        estimated velocity: the estimate at the loop time when the velocity samples arrive
        late (their latency is then an extrapolation, a·τ²/2, not a lag, a·τ)."""
        pos, vel = self.estimate
        h = float(t) - self._t
        if h:
            pos += vel * h
        return pos, vel

    def fuse(self, pos_fix: F64, t_fix: float | F64) -> np.ndarray:
        """Fuse the fixes ``pos_fix`` (N, 3) m sampled at ``t_fix`` s (one time, or one per
        drone (N,)); returns the (N,) mask of the drones whose fix was fused (new and
        finite). Call it after :meth:`propagate` to the current time."""
        if math.isnan(self._t):
            raise ValueError("fuse before reset")
        p = np.asarray(pos_fix, dtype=np.float64).reshape(self.n, 3)
        tk = np.broadcast_to(np.asarray(t_fix, dtype=np.float64), (self.n,))
        new = tk > self._last_fix
        new &= np.isfinite(p).all(axis=1)
        new &= np.isfinite(tk)
        if not np.count_nonzero(new):
            return new
        np.copyto(self._last_fix, tk, where=new)
        ts = np.minimum(tk, self._t)  # a fix stamped ahead of the estimate is a current one
        nu = p - self._at(ts)
        nu[~new] = 0.0
        dx = nu * self.k_pos
        db = nu * self.k_bias
        lag = (self._t - ts)[:, None]
        self._pos += dx - db * lag
        self._bias += db
        self._a += dx + db * ts[:, None]
        self._b -= db
        return new

    def update(
        self, vel: F64, t_vel: float, pos_fix: F64, t_fix: float | F64, t: float
    ) -> tuple[F64, F64]:
        """One control period: the latest velocity sample (N, 3) m/s of time ``t_vel`` s and
        the latest fix (N, 3) m of time(s) ``t_fix`` in, the (position, velocity) estimate
        at the loop time ``t`` s out. The first call (no :meth:`reset` yet) starts from
        that fix and velocity."""
        if math.isnan(self._t):
            self.reset(pos_fix, vel, t_vel)
        else:
            self.propagate(vel, t_vel)
        self.fuse(pos_fix, t_fix)
        return self.predict(t)

    def _store(self) -> None:
        """Append the current estimate to the ring buffer as y = x̂ − A − B·t."""
        self._head = (self._head + 1) % self._len
        self._times[self._head] = self._t
        y = self._ys[self._head]
        np.multiply(self._b, self._t, out=y)
        y += self._a
        np.subtract(self._pos, y, out=y)

    def _at(self, tk: F64) -> F64:
        """The estimate (N, 3) at times ``tk`` (N,) ≤ now, as corrected by every fusion so
        far: interpolated in the buffer, clamped to its oldest entry."""
        order = (self._head + 1 + np.arange(self._len)) % self._len  # oldest first
        times = self._times[order]
        first = int(np.searchsorted(times, -math.inf, side="right"))  # unfilled slots
        valid = times[first:]
        j = np.searchsorted(valid, tk, side="right") - 1
        j = np.clip(j, 0, valid.size - 1)
        j1 = np.minimum(j + 1, valid.size - 1)
        t0, t1 = valid[j], valid[j1]
        span = t1 - t0
        w = np.divide(tk - t0, span, out=np.zeros(self.n), where=span > 0)
        np.clip(w, 0.0, 1.0, out=w)
        y0 = self._ys[order[first + j], self._rows]
        y1 = self._ys[order[first + j1], self._rows]
        y: F64 = y0 + (y1 - y0) * w[:, None]
        tc = np.clip(tk, valid[0], valid[-1])[:, None]
        y += self._a
        y += self._b * tc
        return y
