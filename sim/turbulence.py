"""Dryden turbulence, MIL-F-8785C low-altitude model, spatially correlated over the fleet.

Conventions (the ones this module implements; tests check them):

* **Intensities and scale lengths** (MIL-F-8785C §3.7, low altitude, h in ft,
  clamped to 10 ≤ h ≤ 1000 ft)::

      σ_w = 0.1 · W20,   σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4
      L_w = h,           L_u = L_v = h / (0.177 + 0.000823 h)^1.2

  with W20 the wind speed at 20 ft: 15 / 30 / 45 kt for light / moderate / severe.
  Everything is converted to SI (m, m/s) at the interface.
* **Axes**: u along the mean wind (horizontal, the direction it blows *to*),
  v horizontal and 90° to its right, w up. Without a steady wind, u points north.
  The result is returned in the local frame (x north, y east, z up).
* **Shaping filters** (unit-intensity white noise, spectra normalised so that
  ``∫₀^∞ Φ(ω) dω = σ²``, ω in rad/s)::

      H_u(s) = σ_u √(2 L_u / (π V)) / (1 + (L_u/V) s)
      H_v(s) = σ_v √(L_v / (π V)) (1 + √3 (L_v/V) s) / (1 + (L_v/V) s)²     (w alike)

  V is the mean wind speed (Taylor's frozen-turbulence hypothesis for a
  hovering vehicle: the air moves past the drone), floored at ``v_min``.
  The filters are discretised *exactly* (zero-order-hold of the state, Van
  Loan's method for the noise covariance) and start from their stationary
  distribution, so the sampled variance is σ² at any step size.
* **Spatial correlation**: independent filter banks sit on a lattice of nodes
  (horizontal spacing ``dx``, vertical ``dz``; each node uses the scale lengths
  and intensities of its own altitude). A drone feels the trilinear blend of
  its 8 surrounding nodes, renormalised by √Σw² so its variance stays σ².
  Two drones a few metres apart share most of their weights and feel nearly
  the same gust; drones further apart than the spacing are independent.
  Drones outside the lattice take its nearest face (the lattice covers the
  show's box plus a margin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm, solve_discrete_lyapunov

from shared.frames import F64

__all__ = ["LEVELS_W20", "DrydenField", "dryden_params", "dryden_psd"]

FT = 0.3048  # m per ft
KT = 0.514444  # m/s per kt
LEVELS_W20: dict[str, float] = {"light": 15 * KT, "moderate": 30 * KT, "severe": 45 * KT}
"""W20 (m/s, wind at 20 ft) per MIL-F-8785C turbulence level."""


def dryden_params(h_m: F64 | float, w20: float) -> tuple[F64, F64, F64, F64]:
    """(σ_u = σ_v, σ_w) in m/s and (L_u = L_v, L_w) in m at altitude h (m)."""
    h = np.clip(np.asarray(h_m, dtype=np.float64) / FT, 10.0, 1000.0)
    base = 0.177 + 0.000823 * h
    sw = np.full_like(h, 0.1 * w20)
    su = sw / base**0.4
    lw = h * FT
    lu = h / base**1.2 * FT
    return su, sw, lu, lw


def dryden_psd(omega: F64, sigma: float, length: float, v: float, kind: str) -> F64:
    """One-sided Φ(ω) (m²/s² per rad/s) of a Dryden component: ``kind`` 'u' or 'vw'."""
    a = length / v
    x = (a * omega) ** 2
    if kind == "u":
        out: F64 = sigma**2 * 2 * a / math.pi / (1 + x)
        return out
    out = sigma**2 * a / math.pi * (1 + 3 * x) / (1 + x) ** 2
    return out


def _discretise(a: F64, b: F64, q: float, dt: float) -> tuple[F64, F64]:
    """Exact (A_d, chol Q_d) of dx = A x dt + B dW with E[dW²] = q dt (Van Loan)."""
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = q * np.outer(b, b)
    m[n:, n:] = a.T
    e = expm(m * dt)
    ad = e[n:, n:].T
    qd = ad @ e[:n, n:]
    qd = 0.5 * (qd + qd.T)
    return ad, np.linalg.cholesky(qd + 1e-15 * np.eye(n))


@dataclass
class _Bank:
    """Filters for one component at every node: x_{k+1} = A x_k + L z, y = C x."""

    ad: F64  # (M, s, s)
    chol: F64  # (M, s, s)
    c: F64  # (M, s)
    x: F64  # (M, s)

    def step(self, rng: np.random.Generator) -> None:
        z = rng.standard_normal(self.x.shape)
        a, lc, x = self.ad, self.chol, self.x
        if x.shape[1] == 1:
            self.x = a[:, 0, :] * x + lc[:, 0, :] * z
            return
        x0 = a[:, 0, 0] * x[:, 0] + a[:, 0, 1] * x[:, 1] + lc[:, 0, 0] * z[:, 0]
        x1 = (
            a[:, 1, 0] * x[:, 0]
            + a[:, 1, 1] * x[:, 1]
            + lc[:, 1, 0] * z[:, 0]
            + lc[:, 1, 1] * z[:, 1]
        )
        self.x = np.stack((x0, x1), axis=1)

    def out(self) -> F64:
        y: F64 = (self.c * self.x).sum(axis=1)
        return y


def _bank(
    sigma: F64, length: F64, v: float, order: int, dt: float, rng: np.random.Generator
) -> _Bank:
    m = sigma.shape[0]
    ad = np.zeros((m, order, order))
    ch = np.zeros_like(ad)
    c = np.zeros((m, order))
    x = np.zeros((m, order))
    cache: dict[tuple[float, float], tuple[F64, F64, F64, F64]] = {}
    for k in range(m):  # one per distinct altitude layer (cached), not per drone
        key = (float(sigma[k]), float(length[k]))
        if key not in cache:
            bb = v / key[1]
            if order == 1:
                a = np.array([[-bb]])
                b = np.array([1.0])
                cc = np.array([key[0] * math.sqrt(2 * key[1] / (math.pi * v)) * bb])
            else:
                a = np.array([[0.0, 1.0], [-bb * bb, -2 * bb]])
                b = np.array([0.0, 1.0])
                kk = key[0] * math.sqrt(key[1] / (math.pi * v))
                cc = kk * np.array([bb * bb, math.sqrt(3) * bb])
            # q = π: with Φ normalised to ∫₀^∞ Φ dω = σ², the driving noise has intensity π.
            adk, chk = _discretise(a, b, math.pi, dt)
            p = solve_discrete_lyapunov(adk, chk @ chk.T)
            cache[key] = (adk, chk, cc, np.linalg.cholesky(p + 1e-15 * np.eye(order)))
        adk, chk, cc, pch = cache[key]
        ad[k], ch[k], c[k] = adk, chk, cc
        x[k] = pch @ rng.standard_normal(order)  # stationary start
    return _Bank(ad, ch, c, x)


@dataclass
class DrydenField:
    """Dryden gusts (m/s, local frame) on a lattice, blended at the drones' positions.

    ``w20`` m/s; ``mean_speed`` m/s (Taylor's V, floored at ``v_min``);
    ``downwind`` unit vector (3,) of the mean wind; ``bounds`` ((xmin, ymin), (xmax, ymax))
    of the area to cover (m), or ``None`` to size it from the first positions seen.
    """

    w20: float
    mean_speed: float
    downwind: F64
    rng: np.random.Generator
    bounds: tuple[tuple[float, float], tuple[float, float]] | None = None
    dx: float = 20.0
    dz: float = 8.0
    top: float = 160.0
    margin: float = 60.0
    v_min: float = 2.0
    _banks: list[_Bank] = field(default_factory=list, repr=False)
    _dt: float | None = None
    _t: float | None = None
    _origin: F64 = field(default_factory=lambda: np.zeros(3), repr=False)
    _shape: tuple[int, int, int] = (0, 0, 0)

    @property
    def speed(self) -> float:
        return max(self.mean_speed, self.v_min)

    def _build(self, pos: F64, dt: float) -> None:
        if self.bounds is None:
            lo, hi = pos[:, :2].min(axis=0), pos[:, :2].max(axis=0)
        else:
            lo, hi = np.array(self.bounds[0]), np.array(self.bounds[1])
        lo, hi = lo - self.margin, hi + self.margin
        nx = max(2, math.ceil((hi[0] - lo[0]) / self.dx) + 1)
        ny = max(2, math.ceil((hi[1] - lo[1]) / self.dx) + 1)
        nz = max(2, math.ceil(self.top / self.dz) + 1)
        self._origin = np.array([lo[0], lo[1], 0.0])
        self._shape = (nx, ny, nz)
        z = np.arange(nz) * self.dz
        zz = np.broadcast_to(z, (nx, ny, nz)).ravel()
        su, sw, lu, lw = dryden_params(zz, self.w20)
        v = self.speed
        self._banks = [
            _bank(su, lu, v, 1, dt, self.rng),
            _bank(su, lu, v, 2, dt, self.rng),
            _bank(sw, lw, v, 2, dt, self.rng),
        ]
        self._dt = dt

    def node_values(self) -> F64:
        """(M, 3) current (u, v, w) at the lattice nodes (m/s, wind axes)."""
        return np.stack([b.out() for b in self._banks], axis=-1)

    def velocity(self, t: float, pos: F64) -> F64:
        """Turbulent air velocity (N, 3) m/s, local frame, at time t (s, non-decreasing)."""
        if self._t is None:
            self._build(pos, 0.02)
            self._t = t
        elif t > self._t + 1e-12:
            dt = t - self._t
            if self._dt is None or abs(dt - self._dt) > 1e-9 * max(1.0, dt):
                self._rediscretise(dt)
            self._step_banks()
            self._t = t
        uvw = self._blend(pos, self.node_values())
        d = self.downwind
        right = np.array([-d[1], d[0], 0.0])  # 90° clockwise seen from above (x north, y east)
        out: F64 = uvw[:, :1] * d + uvw[:, 1:2] * right
        out[:, 2] += uvw[:, 2]
        return out

    def _step_banks(self) -> None:
        """Step the three banks: one draw of all their noise (the same stream as drawing
        bank by bank), the two second-order banks (v, w) fused into one."""
        u, v, w = self._banks
        m = u.x.shape[0]
        z = self.rng.standard_normal(m * (1 + 2 + 2))
        u.x = u.ad[:, 0, :] * u.x + u.chol[:, 0, :] * z[:m, None]
        c = self._vw_coeffs()
        zz = z[m:].reshape(2 * m, 2)
        z0, z1 = zz[:, 0], zz[:, 1]
        x = np.concatenate((v.x, w.x))
        x0, x1 = x[:, 0], x[:, 1]
        y = np.empty_like(x)
        y[:, 0] = c[0] * x0 + c[1] * x1 + c[4] * z0
        y[:, 1] = c[2] * x0 + c[3] * x1 + c[5] * z0 + c[6] * z1
        v.x, w.x = y[:m], y[m:]

    def _vw_coeffs(self) -> F64:
        """(7, 2M): a00, a01, a10, a11, l00, l10, l11 of the v and w banks, stacked."""
        c = self.__dict__.get("_vw")
        v, w = self._banks[1], self._banks[2]
        of = self.__dict__.get("_vw_of")
        if c is None or of is None or of[0] is not v or of[1] is not w:
            a = np.concatenate((v.ad, w.ad))
            lc = np.concatenate((v.chol, w.chol))
            c = np.stack(
                (
                    a[:, 0, 0],
                    a[:, 0, 1],
                    a[:, 1, 0],
                    a[:, 1, 1],
                    lc[:, 0, 0],
                    lc[:, 1, 0],
                    lc[:, 1, 1],
                )
            )
            self.__dict__["_vw"], self.__dict__["_vw_of"] = c, (v, w)
        out: F64 = c
        return out

    def _rediscretise(self, dt: float) -> None:
        keep = [b.x for b in self._banks]
        nx, ny, nz = self._shape
        zz = np.broadcast_to(np.arange(nz) * self.dz, (nx, ny, nz)).ravel()
        su, sw, lu, lw = dryden_params(zz, self.w20)
        v = self.speed
        self._banks = [
            _bank(su, lu, v, 1, dt, self.rng),
            _bank(su, lu, v, 2, dt, self.rng),
            _bank(sw, lw, v, 2, dt, self.rng),
        ]
        for b, x in zip(self._banks, keep, strict=True):
            b.x = x
        self._dt = dt

    def _blend(self, pos: F64, values: F64) -> F64:
        nx, ny, nz = self._shape
        g = (pos - self._origin) / np.array([self.dx, self.dx, self.dz])
        hi = np.array([nx - 1, ny - 1, nz - 1], dtype=np.float64)
        np.clip(g, 0.0, hi - 1e-9, out=g)
        i0 = np.floor(g).astype(np.int64)
        f = (g - i0).T
        n = pos.shape[0]
        wa = np.empty((2, 3, n))  # weight of the lower and the upper node, per axis
        np.subtract(1.0, f, out=wa[0])
        wa[1] = f
        # Corner weights w = wx·wy·wz, corner-major (8, N), corners ordered (cx, cy, cz);
        # sums over the corner axis run corner by corner, in that order.
        w = (wa[:, None, None, 0] * wa[None, :, None, 1] * wa[None, None, :, 2]).reshape(8, n)
        base = (i0[:, 0] * ny + i0[:, 1]) * nz + i0[:, 2]
        idx = _corner_offsets(ny, nz)[:, None] + base
        vals = values.take(idx, axis=0)  # (8, N, 3)
        vals *= w[:, :, None]
        out: F64 = vals.sum(axis=0)
        w *= w
        out /= np.sqrt(w.sum(axis=0))[:, None]
        return out


def _corner_offsets(ny: int, nz: int) -> np.ndarray:
    c = np.arange(8)
    cx, cy, cz = c >> 2, (c >> 1) & 1, c & 1
    out: np.ndarray = (cx * ny + cy) * nz + cz
    return out
