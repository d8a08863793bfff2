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
  The filters are discretised *exactly* (the state transition e^{AΔ} and the
  noise covariance Q_d = P − A_d P A_dᵀ of the stationary covariance P, in closed
  form) and start from their stationary distribution, so the sampled variance
  is σ² at any step size.
* **Spatial correlation**: independent filter banks sit on a lattice of nodes
  (horizontal spacing ``dx``, vertical ``dz``; each node uses the scale lengths
  and intensities of its own altitude). A drone feels the trilinear blend of
  its 8 surrounding nodes, renormalised by √Σw² so its variance stays σ².
  Two drones a few metres apart share most of their weights and feel nearly
  the same gust; drones further apart than the spacing are independent.
  Drones outside the lattice take its nearest face (the lattice covers the
  show's box plus a margin, and up to ``top``: the rehearsal caps it two layers
  above the highest planned drone).
* **Update rate** (a speed convention, not part of the standard): the lattice
  runs at its own fixed step Δ = ``update_dt`` (0.1 s), each filter discretised
  exactly for Δ, whatever rate the caller queries at; the white noise for
  ``noise_block`` steps is drawn at once (the same stream as step by step).
  Between two lattice steps a drone feels the linear interpolation in time of
  the blends at those steps, both taken with its position at the start of the
  interval before (so the value is continuous in time; the position it is
  sampled at lags by at most 2Δ, well under the 20 m spacing). The filters'
  corner frequencies V/(2πL) stay below ~0.5 Hz (L_w = 3 m at the ground
  layer, 10 m/s), far under 1/(2Δ) = 5 Hz; the interpolation removes the
  spectrum above that and lowers the variance between updates by (1 − ρ(Δ))/3
  on average (ρ the normalised autocorrelation at lag Δ): in a 6 m/s wind
  under 1.3 % for u and v at any height and for w above 30 m, 3.6 % for w at
  8 m and 8.6 % on the ground layer (w, z = 0, only felt below 8 m). At the
  lattice steps themselves the values are the exact filter outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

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


def _discretise(b: float, order: int, q: float, dt: float) -> tuple[F64, F64, F64]:
    """Exact (A_d, chol Q_d, chol P) of the shaping filter's state with pole(s) at −b.

    First order: dx = −b x dt + dW; second order (a double pole): ẍ = −b² x − 2b ẋ + ẇ,
    state (x, ẋ); E[dW²] = q dt. In closed form: e^{AΔ}, the stationary covariance P
    (A P + P Aᵀ + q B Bᵀ = 0) and, since the discretisation is exact,
    Q_d = P − A_d P A_dᵀ (no matrix exponential, no Lyapunov solver: the LAPACK
    calls for these 2×2 problems cost more than the rest of the set-up).
    """
    e = math.exp(-b * dt)
    if order == 1:
        ad = np.array([[e]])
        p = np.array([[q / (2 * b)]])
    else:
        ad = e * np.array([[1 + b * dt, dt], [-b * b * dt, 1 - b * dt]])
        p = np.diag([q / (4 * b**3), q / (4 * b)])
    qd = p - ad @ p @ ad.T
    qd = 0.5 * (qd + qd.T)
    return ad, _chol(qd), _chol(p)


def _chol(m: F64) -> F64:
    """Cholesky factor of a 1×1 or 2×2 covariance (regularised by 1e-15 I)."""
    if m.shape[0] == 1:
        return np.sqrt(m + 1e-15)
    a, c = m[0, 0] + 1e-15, m[1, 1] + 1e-15
    l00 = math.sqrt(a)
    l10 = m[1, 0] / l00
    return np.array([[l00, 0.0], [l10, math.sqrt(max(c - l10 * l10, 0.0))]])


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
    # One discretisation per distinct altitude layer (σ, L), not per node.
    keys, inv = np.unique(np.column_stack((sigma, length)), axis=0, return_inverse=True)
    inv = inv.reshape(m)
    u = keys.shape[0]
    ad_u = np.zeros((u, order, order))
    ch_u = np.zeros_like(ad_u)
    c_u = np.zeros((u, order))
    p_u = np.zeros_like(ad_u)
    for k in range(u):
        sig, ln = float(keys[k, 0]), float(keys[k, 1])
        bb = v / ln
        if order == 1:
            cc = np.array([sig * math.sqrt(2 * ln / (math.pi * v)) * bb])
        else:
            kk = sig * math.sqrt(ln / (math.pi * v))
            cc = kk * np.array([bb * bb, math.sqrt(3) * bb])
        # q = π: with Φ normalised to ∫₀^∞ Φ dω = σ², the driving noise has intensity π.
        ad_u[k], ch_u[k], p_u[k] = _discretise(bb, order, math.pi, dt)
        c_u[k] = cc
    z = rng.standard_normal((m, order))  # stationary start (the stream of node-by-node draws)
    x = np.einsum("mij,mj->mi", p_u[inv], z)
    return _Bank(ad_u[inv], ch_u[inv], c_u[inv], x)


@dataclass
class DrydenField:
    """Dryden gusts (m/s, local frame) on a lattice, blended at the drones' positions.

    ``w20`` m/s; ``mean_speed`` m/s (Taylor's V, floored at ``v_min``);
    ``downwind`` unit vector (3,) of the mean wind; ``bounds`` ((xmin, ymin), (xmax, ymax))
    of the area to cover (m), or ``None`` to size it from the first positions seen.
    ``update_dt`` (s) is the lattice's own step and ``noise_block`` how many of its
    steps one noise draw covers (see the module docstring).
    """

    w20: float
    mean_speed: float
    downwind: F64
    rng: np.random.Generator
    bounds: tuple[tuple[float, float], tuple[float, float]] | None = None
    dx: float = 20.0
    dz: float = 8.0
    top: float = 160.0
    margin: float = 20.0
    v_min: float = 2.0
    update_dt: float = 0.1
    noise_block: int = 16
    _banks: list[_Bank] = field(default_factory=list, repr=False)
    _t0: float | None = None
    _origin: F64 = field(default_factory=lambda: np.zeros(3), repr=False)
    _shape: tuple[int, int, int] = (0, 0, 0)
    _table: F64 = field(default_factory=lambda: np.zeros((0, 0, 3)), repr=False)
    _table_k0: int = 0  # lattice step of _table[0]
    _k: int = -2  # the interval [k, k+1] the per-drone values below belong to
    _a: F64 | None = field(default=None, repr=False)  # (N, 3) value at step k
    _b: F64 | None = field(default=None, repr=False)  # (N, 3) value at step k + 1
    _d: F64 | None = field(default=None, repr=False)  # _b − _a
    _tmp: F64 | None = field(default=None, repr=False)

    @property
    def speed(self) -> float:
        return max(self.mean_speed, self.v_min)

    def _build(self, pos: F64) -> None:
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
        v, dt = self.speed, self.update_dt
        self._banks = [
            _bank(su, lu, v, 1, dt, self.rng),
            _bank(su, lu, v, 2, dt, self.rng),
            _bank(sw, lw, v, 2, dt, self.rng),
        ]
        d = self.downwind
        # Columns: where u (downwind), v (90° clockwise seen from above) and w (up) point.
        self._axes = np.array([[d[0], -d[1], 0.0], [d[1], d[0], 0.0], [0.0, 0.0, 1.0]])
        self._table = self._local(self.node_values().T)[None]
        self._table_k0 = 0

    def node_values(self) -> F64:
        """(M, 3) current (u, v, w) at the lattice nodes (m/s, wind axes)."""
        return np.stack([b.out() for b in self._banks], axis=-1)

    def _local(self, uvw: F64) -> F64:
        out: F64 = np.einsum("...im,ji->...jm", uvw, self._axes)  # not BLAS: see sim.rehearsal
        return out

    def velocity(self, t: float, pos: F64) -> F64:
        """Turbulent air velocity (N, 3) m/s, local frame, at time t (s, non-decreasing)."""
        out = np.zeros(pos.shape)
        self.add_to(out, t, pos)
        return out

    def add_to(self, out: F64, t: float, pos: F64) -> None:
        """Add the turbulent air velocity at time t (s, non-decreasing) to ``out`` (N, 3)."""
        if self._t0 is None:
            self._build(pos)
            self._t0 = t
        x = (t - self._t0) / self.update_dt
        k = math.floor(x + 1e-9)
        if k < self._table_k0:
            raise ValueError(f"turbulence queried at t = {t} s, before the lattice's steps kept")
        a, d = self._a, self._d
        if k != self._k or a is None or d is None or a.shape != pos.shape:
            a, d = self._interval(k, pos)
        out += a
        s = x - k
        if s > 1e-9:
            tmp = self._tmp
            if tmp is None or tmp.shape != d.shape:
                tmp = self._tmp = np.empty_like(d)
            np.multiply(d, s, out=tmp)
            out += tmp

    def _interval(self, k: int, pos: F64) -> tuple[F64, F64]:
        """Per-drone values at lattice steps k and k + 1 (continuing the last interval)."""
        self._advance_to(k + 1)
        j = k - self._table_k0
        idx, w = self._weights(pos)
        b0 = self._b
        a = b0 if self._k == k - 1 and b0 is not None and b0.shape == pos.shape else None
        if a is None:
            a = _gather(idx, w, self._table[j])
        b = _gather(idx, w, self._table[j + 1])
        d = b - a
        self._k, self._a, self._b, self._d = k, a, b, d
        return a, d

    def _advance_to(self, k: int) -> None:
        """Make sure the node table holds lattice steps k − 1 and k."""
        last = self._table_k0 + self._table.shape[0] - 1
        if k <= last:
            return
        rows = max(self.noise_block, k - last)
        new = self._local(self._run(rows))
        keep = self._table[-1:]
        self._table = np.concatenate((keep, new))
        self._table_k0 = last

    def _run(self, rows: int) -> F64:
        """Step the three banks ``rows`` times: (rows, 3, M) node values (u, v, w).

        One draw covers every step (the same stream as drawing step by step and bank
        by bank); the two second-order banks (v, w) run fused as one.
        """
        u, v, w = self._banks
        m = u.x.shape[0]
        z = self.rng.standard_normal((rows, m * 5))
        au, lu, cu = u.ad[:, 0, 0], u.chol[:, 0, 0], u.c[:, 0]
        # v and w side by side: state (2, 2M), transition (2, 2, 2M), noise gain (2, 2, 2M).
        a = np.ascontiguousarray(np.concatenate((v.ad, w.ad)).transpose(1, 2, 0))
        lc = np.ascontiguousarray(np.concatenate((v.chol, w.chol)).transpose(1, 2, 0))
        cv = np.ascontiguousarray(np.concatenate((v.c, w.c)).T)  # (2, 2M)
        xu = u.x[:, 0].copy()
        x = np.ascontiguousarray(np.concatenate((v.x, w.x)).T)  # (2, 2M)
        out = np.empty((rows, 3, m))
        for r in range(rows):
            zr = z[r]
            xu *= au
            xu += lu * zr[:m]
            zz = zr[m:].reshape(2 * m, 2).T  # (2, 2M): the (z0, z1) pair of each node
            x = np.einsum("ijm,jm->im", a, x)
            x += np.einsum("ijm,jm->im", lc, zz)
            np.multiply(cu, xu, out=out[r, 0])
            np.einsum("im,im->m", cv, x, out=out[r, 1:].reshape(2 * m))
        u.x = xu[:, None].copy()
        v.x = np.ascontiguousarray(x[:, :m].T)
        w.x = np.ascontiguousarray(x[:, m:].T)
        return out

    def _weights(self, pos: F64) -> tuple[np.ndarray, F64]:
        """Corner rows (8, N) and trilinear weights (8, N) renormalised by √Σw²."""
        nx, ny, nz = self._shape
        # Axis-major (3, N): every operation below runs along contiguous drone rows.
        g = pos.T - self._origin[:, None]
        g *= 1.0 / np.array([[self.dx], [self.dx], [self.dz]])
        hi = np.array([[nx - 1], [ny - 1], [nz - 1]], dtype=np.float64) - 1e-9
        np.maximum(g, 0.0, out=g)
        np.minimum(g, hi, out=g)
        i0 = g.astype(np.int64)  # g ≥ 0: truncation is the floor
        f = g
        f -= i0
        n = pos.shape[0]
        wa = np.empty((2, 3, n))  # weight of the lower and the upper node, per axis
        np.subtract(1.0, f, out=wa[0])
        wa[1] = f
        # Σ over corners of (wx·wy·wz)² = Π over axes of (w_lo² + w_hi²): normalising
        # each axis's pair normalises the corner weights (on 3N values, not 8N).
        norm = np.einsum("kan,kan->an", wa, wa)
        np.sqrt(norm, out=norm)
        wa /= norm
        # Corner weights w = wx·wy·wz, corner-major (8, N), corners ordered (cx, cy, cz).
        w = (wa[:, None, None, 0] * wa[None, :, None, 1] * wa[None, None, :, 2]).reshape(8, n)
        base = (i0[0] * ny + i0[1]) * nz + i0[2]
        idx = _corner_offsets(ny, nz)[:, None] + base
        return idx, w

    def _blend(self, pos: F64, values: F64) -> F64:
        """Values (M, 3) at the lattice nodes blended at the positions (N, 3)."""
        idx, w = self._weights(pos)
        return _gather(idx, w, np.ascontiguousarray(values.T))


def _gather(idx: np.ndarray, w: F64, values: F64) -> F64:
    """Σ_c w[c, n] · values[:, idx[c, n]] for values (3, M): (N, 3), column-major."""
    out: F64 = np.einsum("cn,jcn->jn", w, values.take(idx, axis=1)).T
    return out


def _vw_coeffs(v: _Bank, w: _Bank) -> tuple[F64, ...]:
    """a00, a01, a10, a11, l00, l10, l11 (2M,) of the v and w banks, stacked."""
    a = np.concatenate((v.ad, w.ad))
    lc = np.concatenate((v.chol, w.chol))
    return (
        a[:, 0, 0].copy(),
        a[:, 0, 1].copy(),
        a[:, 1, 0].copy(),
        a[:, 1, 1].copy(),
        lc[:, 0, 0].copy(),
        lc[:, 1, 0].copy(),
        lc[:, 1, 1].copy(),
    )


def _corner_offsets(ny: int, nz: int) -> np.ndarray:
    c = np.arange(8)
    cx, cy, cz = c >> 2, (c >> 1) & 1, c & 1
    out: np.ndarray = (cx * ny + cy) * nz + cz
    return out
