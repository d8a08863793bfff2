"""Frames, angles and the (v, γ, χ) ↔ velocity-vector conversions.

Local frame everywhere inside Skyform: x = north, y = east, z = up (metres); a show
with an ``origin.heading_deg`` turns its x axis that far clockwise from north, and
:class:`ShowAxes` turns vectors through it where they cross into the autopilot's NED.
Course χ is measured from north, clockwise (rad); flight-path angle γ is
positive climbing (rad). MAVLink uses NED: :func:`enu_up_to_ned` and
:func:`ned_to_local` are the only crossings and are used at the MAVLink edge only.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

__all__ = [
    "F64",
    "ShowAxes",
    "body_to_local",
    "cos_sin_deg",
    "local_to_ned",
    "local_to_ned3",
    "ned_to_local",
    "ned_to_local3",
    "polar_from_velocity",
    "rotation_and_derivatives",
    "velocity_from_polar",
    "wrap_angle",
]


def wrap_angle(a: F64 | float) -> F64:
    """Wrap angles (rad) to [-π, π)."""
    x = np.asarray(a, dtype=np.float64)
    if x.ndim == 0:
        return np.asarray((x + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)
    out: F64 = x + np.pi
    np.remainder(out, 2.0 * np.pi, out=out)
    out -= np.pi
    return out


def velocity_from_polar(v: F64, gamma: F64, chi: F64) -> F64:
    """Velocity vector (…, 3) in the local frame from speed v (m/s), γ and χ (rad)."""
    v, gamma, chi = np.broadcast_arrays(
        np.asarray(v, dtype=np.float64),
        np.asarray(gamma, dtype=np.float64),
        np.asarray(chi, dtype=np.float64),
    )
    out: F64 = np.empty((*v.shape, 3))
    vc = v * np.cos(gamma)
    x, y, z = out[..., 0], out[..., 1], out[..., 2]
    np.cos(chi, out=x)
    x *= vc
    np.sin(chi, out=y)
    y *= vc
    np.sin(gamma, out=z)
    z *= v
    return out


def polar_from_velocity(
    vel: F64, chi_hold: F64 | None = None, min_xy: float = 1e-3
) -> tuple[F64, F64, F64]:
    """Speed (m/s), flight-path angle and course (rad) of local-frame velocities (…, 3).

    Where the horizontal speed is below ``min_xy`` the course is undefined; it is
    taken from ``chi_hold`` (e.g. the previous course) when given, else 0.
    """
    vxy = np.hypot(vel[..., 0], vel[..., 1])
    v = np.sqrt(vxy * vxy + vel[..., 2] * vel[..., 2])
    gamma = np.arctan2(vel[..., 2], vxy)
    chi = np.arctan2(vel[..., 1], vel[..., 0])
    if chi_hold is not None:
        chi = np.where(vxy < min_xy, chi_hold, chi)
    else:
        chi = np.where(vxy < min_xy, 0.0, chi)
    return v, gamma, chi


def rotation_and_derivatives(
    chi: F64, gamma: F64, chi_d: F64, gamma_d: F64, chi_dd: F64, gamma_dd: F64
) -> tuple[F64, F64, F64]:
    """T(χ0, γ0) and its first two time derivatives, each shaped (…, 3, 3).

    The columns of T are the virtual structure's body axes expressed in the local
    frame: forward (along heading and flight-path angle), right, up. A body
    offset ``p_body = [forward, right, up]`` maps to ``T @ p_body``.
    """
    cx, sx, cg, sg = np.cos(chi), np.sin(chi), np.cos(gamma), np.sin(gamma)
    z = np.zeros_like(cx)

    def mat(f: tuple[F64, F64, F64], r: tuple[F64, F64, F64], u: tuple[F64, F64, F64]) -> F64:
        cols = [np.stack(c, axis=-1) for c in (f, r, u)]
        return np.stack(cols, axis=-1)

    # Partial derivatives of each column with respect to χ and γ.
    f = (cg * cx, cg * sx, sg)
    r = (-sx, cx, z)
    u = (-sg * cx, -sg * sx, cg)
    f_x, f_g = (-cg * sx, cg * cx, z), (-sg * cx, -sg * sx, cg)
    r_x, r_g = (-cx, -sx, z), (z, z, z)
    u_x, u_g = (sg * sx, -sg * cx, z), (-cg * cx, -cg * sx, -sg)
    f_xx, f_xg, f_gg = (-cg * cx, -cg * sx, z), (sg * sx, -sg * cx, z), (-cg * cx, -cg * sx, -sg)
    r_xx = (sx, -cx, z)
    u_xx, u_xg, u_gg = (sg * cx, sg * sx, z), (cg * sx, -cg * cx, z), (sg * cx, sg * sx, -cg)
    zero3 = (z, z, z)
    T = mat(f, r, u)
    Tx, Tg = mat(f_x, r_x, u_x), mat(f_g, r_g, u_g)
    Txx, Txg, Tgg = mat(f_xx, r_xx, u_xx), mat(f_xg, zero3, u_xg), mat(f_gg, zero3, u_gg)
    a = chi_d[..., None, None]
    b = gamma_d[..., None, None]
    Td = Tx * a + Tg * b
    Tdd = (
        Txx * a * a
        + 2.0 * Txg * a * b
        + Tgg * b * b
        + Tx * chi_dd[..., None, None]
        + Tg * gamma_dd[..., None, None]
    )
    return T, Td, Tdd


def body_to_local(T: F64, p_body: F64) -> F64:
    """Apply T (…, 3, 3) to body offsets (…, N, 3) → local offsets (…, N, 3).

    The result is laid out axis-major (each (N, 3) slice column-major, F-order), the
    layout the fleet's per-axis arithmetic runs fastest on.
    """
    # T · pᵀ, then viewed back as (…, N, 3). matmul, not einsum: a stacked product of a
    # 3×3 and a 3×N (a transposed, hence BLAS-ready, view) is one small gemm per stack
    # entry, 4-7× quicker than einsum's batched loop (50 × 1000 drones: 0.3 vs 1.3-2.4 ms).
    out: F64 = np.swapaxes(np.matmul(T, np.swapaxes(p_body, -1, -2)), -1, -2)
    return out


def local_to_ned(v: F64) -> F64:
    """Local (north, east, up) vectors → NED (north, east, down)."""
    out: F64 = np.array(v, dtype=np.float64, copy=True)
    out[..., 2] = -out[..., 2]
    return out


def ned_to_local(v: F64) -> F64:
    """NED (north, east, down) vectors → local (north, east, up)."""
    return local_to_ned(v)


Vec3 = tuple[float, float, float]


def local_to_ned3(v: Vec3) -> Vec3:
    """One local (north, east, up) vector as plain floats → NED, without numpy (the
    agent's per-tick MAVLink edge, where an array call costs more than the arithmetic)."""
    return (v[0], v[1], -v[2])


def ned_to_local3(v: Vec3) -> Vec3:
    """One NED (north, east, down) vector as plain floats → local (north, east, up)."""
    return local_to_ned3(v)


def cos_sin_deg(deg: float) -> tuple[float, float]:
    """(cos, sin) of an angle in degrees, exact at multiples of 90° (where floating point
    gives cos 90° = 6e-17), so that a heading or bearing of 0/90/180/270 changes nothing."""
    q = deg / 90.0
    if q == round(q):
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[round(q) % 4]
    a = math.radians(deg)
    return math.cos(a), math.sin(a)


class ShowAxes:
    """A show frame whose x axis points ``heading_deg`` clockwise from true north (the
    show's ``origin.heading_deg``; y is 90° clockwise from x, z up), and its MAVLink edge.

    The autopilot's NED is north-aligned whatever the show's heading, so every vector
    crossing that edge turns through the heading: a show's (x, y) is
    (x cos h − y sin h, x sin h + y cos h) in (north, east). With h = 0 this is exactly
    :func:`local_to_ned3` / :func:`ned_to_local3`. Plain floats for the per-tick path.
    """

    __slots__ = ("c", "heading_deg", "s")

    def __init__(self, heading_deg: float = 0.0) -> None:
        self.heading_deg = float(heading_deg)
        self.c, self.s = cos_sin_deg(self.heading_deg)

    def to_ned(self, v: Vec3) -> Vec3:
        """A show-frame vector (x, y, up) → NED (north, east, down)."""
        x, y, z = v
        return (x * self.c - y * self.s, x * self.s + y * self.c, -z)

    def from_ned(self, v: Vec3) -> Vec3:
        """NED (north, east, down) → the show frame (x, y, up)."""
        n, e, d = v
        return (n * self.c + e * self.s, -n * self.s + e * self.c, -d)

    def to_north(self, pos: F64) -> F64:
        """Show-frame positions (…, 3) → the north-aligned local frame (x north, y east, z up)."""
        p = np.asarray(pos, dtype=np.float64)
        out = p.copy()
        out[..., 0] = p[..., 0] * self.c - p[..., 1] * self.s
        out[..., 1] = p[..., 0] * self.s + p[..., 1] * self.c
        return out

    def from_north(self, pos: F64) -> F64:
        """The inverse of :meth:`to_north`: north-aligned local positions → the show frame."""
        p = np.asarray(pos, dtype=np.float64)
        out = p.copy()
        out[..., 0] = p[..., 0] * self.c + p[..., 1] * self.s
        out[..., 1] = -p[..., 0] * self.s + p[..., 1] * self.c
        return out
