"""Pure, vectorised evaluation of a show: where every drone should be, and in which colour.

The desired position of drone i is ``x0(t) + T(χ0, γ0) · p_i^body(t)`` (the
design paper's virtual structure) with analytic time derivatives of both the
rotation and the (possibly morphing) offsets. Local frame x north, y east,
z up; m, m/s, m/s², rad.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from shared.control.types import Reference
from shared.frames import F64, ShowAxes, body_to_local, rotation_and_derivatives
from shared.show.interp import Interpolant, Linear, MinJerk, Spline, Step, make_interpolant
from shared.show.model import Show

__all__ = ["VELOCITY_HOLD_SPEED", "CompiledShow", "LeaderState", "ShowSample", "compile_show"]

VELOCITY_HOLD_SPEED = 1.0
"""Below this leader speed (m/s) ``orientation: velocity`` holds the last heading/pitch."""

_ORIENTATION_SAMPLE_S = 0.1
_ORIENTATION_SMOOTH_S = 1.0


@dataclass(frozen=True)
class LeaderState:
    """Virtual leader at time(s) t: position/derivatives (…, 3), angles and rates (…)."""

    pos: F64
    vel: F64
    acc: F64
    chi: F64
    gamma: F64
    chi_rate: F64
    gamma_rate: F64
    chi_acc: F64
    gamma_acc: F64


@dataclass(frozen=True)
class ShowSample:
    """Desired state of every drone at time(s) t: arrays (…, N, 3)."""

    pos: F64
    vel: F64
    acc: F64
    offset: F64
    offset_vel: F64
    leader: LeaderState


def _velocity_orientation(show: Show, pos_i: Interpolant) -> Spline:
    """Heading/pitch that follow the leader's velocity, held while it is slow."""
    kf0 = show.leader.keyframes[0]
    ts = np.arange(0.0, show.duration + _ORIENTATION_SAMPLE_S, _ORIENTATION_SAMPLE_S)
    _, vel, _, _ = pos_i(ts)
    vxy = np.hypot(vel[:, 0], vel[:, 1])
    moving = vxy > VELOCITY_HOLD_SPEED
    idx = np.maximum.accumulate(np.where(moving, np.arange(len(ts)), -1))
    heading = np.where(idx >= 0, np.arctan2(vel[:, 1], vel[:, 0])[np.maximum(idx, 0)], 0.0)
    pitch = np.where(idx >= 0, np.arctan2(vel[:, 2], vxy)[np.maximum(idx, 0)], 0.0)
    heading = np.where(idx >= 0, heading, np.radians(kf0.heading_deg))
    pitch = np.where(idx >= 0, pitch, np.radians(kf0.pitch_deg))
    # Smooth over ~1 s: turning the whole structure on every wiggle of the path
    # would swing outer drones far faster than the leader moves.
    ang = gaussian_filter1d(
        np.column_stack((np.unwrap(heading), pitch)),
        sigma=_ORIENTATION_SMOOTH_S / _ORIENTATION_SAMPLE_S,
        axis=0,
        mode="nearest",
    )
    return Spline(ts, ang)


class CompiledShow:
    """A validated show turned into interpolants, ready for evaluation at any t."""

    def __init__(self, show: Show) -> None:
        self.show = show
        self.n = show.drones
        self.duration = float(show.duration)
        lk = show.leader.keyframes
        lt = np.array([k.t for k in lk])
        self._leader_pos = make_interpolant(show.leader.interp, lt, np.array([k.pos for k in lk]))
        if show.leader.orientation == "velocity":
            self._angles: Interpolant = _velocity_orientation(show, self._leader_pos)
        else:
            ang = np.column_stack(
                (
                    np.unwrap(np.radians([k.heading_deg for k in lk])),
                    np.radians([k.pitch_deg for k in lk]),
                )
            )
            self._angles = make_interpolant(show.leader.interp, lt, ang)
        fk = show.formations.keyframes
        self._offsets = make_interpolant(
            show.formations.interp,
            np.array([k.t for k in fk]),
            np.array([k.offsets for k in fk], dtype=np.float64),
        )
        self._lights: Interpolant | None = None
        if show.lights is not None:
            lks = show.lights.keyframes
            self._lights = make_interpolant(
                show.lights.interp,
                np.array([k.t for k in lks]),
                np.array([k.colors for k in lks], dtype=np.float64),
            )
        self.homes: F64 = self.sample(0.0).pos
        # The show frame against true north (the autopilots' NED): its origin's heading.
        self.axes = ShowAxes(show.origin.heading_deg if show.origin is not None else 0.0)

    def rows(self, rows: list[int] | np.ndarray) -> CompiledShow:
        """The same show restricted to some drones (array rows, slot − 1), in that order.

        An agent evaluates only itself and its neighbours each tick instead of the
        whole fleet; the leader and orientation interpolants are shared.
        """
        idx = np.asarray(rows, dtype=np.int64)
        sub = copy.copy(self)
        sub.n = int(idx.size)
        sub._offsets = _take_rows(self._offsets, idx)
        sub._lights = None if self._lights is None else _take_rows(self._lights, idx)
        sub.homes = self.homes[idx]
        return sub

    def leader(self, t: F64 | float) -> LeaderState:
        """The virtual leader (x0, y0, z0, χ0, γ0) and its derivatives at t."""
        p, v, a, _ = self._leader_pos(t)
        ang, rate, acc, _ = self._angles(t)
        return LeaderState(
            pos=p,
            vel=v,
            acc=a,
            chi=ang[..., 0],
            gamma=ang[..., 1],
            chi_rate=rate[..., 0],
            gamma_rate=rate[..., 1],
            chi_acc=acc[..., 0],
            gamma_acc=acc[..., 1],
        )

    def sample(self, t: F64 | float) -> ShowSample:
        """Desired positions, velocities, accelerations (…, N, 3) at t (scalar or (T,))."""
        ld = self.leader(t)
        T, Td, Tdd = rotation_and_derivatives(
            ld.chi, ld.gamma, ld.chi_rate, ld.gamma_rate, ld.chi_acc, ld.gamma_acc
        )
        turning = bool(np.any(ld.chi_rate) or np.any(ld.gamma_rate) or np.any(ld.chi_acc)) or bool(
            np.any(ld.gamma_acc)
        )
        if self._offsets.times.shape[0] == 1:
            # One formation keyframe: the body offsets are constant, their derivatives 0.
            pb = self._offsets.values[0]
            if turning:
                off = body_to_local(T, pb)
                off_vel = body_to_local(Td, pb)
                off_acc = body_to_local(Tdd, pb)
            else:
                # Nor does the structure turn: a rigid translation with the leader. The
                # sample is read-only broadcast views where nothing varies per drone.
                chi, gamma = np.atleast_1d(ld.chi), np.atleast_1d(ld.gamma)
                if np.ndim(ld.chi) and (not chi.size or np.ptp(chi) or np.ptp(gamma)):
                    off = body_to_local(T, pb)  # angles stepping between keyframes
                else:
                    off0 = body_to_local(T[(0,) * (T.ndim - 2)], pb)  # one T for all t
                    off = np.broadcast_to(off0, (*np.shape(ld.chi), *pb.shape))
                shape = off.shape
                zero = np.broadcast_to(np.zeros(3), shape)
                return ShowSample(
                    pos=ld.pos[..., None, :] + off,
                    vel=np.broadcast_to(ld.vel[..., None, :], shape),
                    acc=np.broadcast_to(ld.acc[..., None, :], shape),
                    offset=off,
                    offset_vel=zero,
                    leader=ld,
                )
        else:
            pb, pbd, pbdd, _ = self._offsets(t)
            off = body_to_local(T, pb)
            off_vel = body_to_local(T, pbd)
            off_acc = body_to_local(T, pbdd)
            if turning:
                off_vel += body_to_local(Td, pb)
                off_acc += body_to_local(Tdd, pb)
                off_acc += 2.0 * body_to_local(Td, pbd)
        return ShowSample(
            pos=ld.pos[..., None, :] + off,
            vel=ld.vel[..., None, :] + off_vel,
            acc=ld.acc[..., None, :] + off_acc,
            offset=off,
            offset_vel=off_vel,
            leader=ld,
        )

    def reference(self, t: float) -> Reference:
        """The control core's reference at one instant t (arrays (N, 3))."""
        s = self.sample(float(t))
        return Reference(
            pos=s.pos,
            vel=s.vel,
            acc=s.acc,
            leader_pos=s.leader.pos,
            leader_vel=s.leader.vel,
            offset=s.offset,
            offset_vel=s.offset_vel,
        )

    def colors(self, t: F64 | float) -> np.ndarray:
        """LED colours (…, N, 3) as uint8; white when the show has no lights."""
        tt = np.asarray(t, dtype=np.float64)
        if self._lights is None:
            return np.full((*tt.shape, self.n, 3), 255, dtype=np.uint8)
        c, _, _, _ = self._lights(tt)
        return np.asarray(np.clip(np.rint(c), 0, 255).astype(np.uint8))

    def colors_steady_until(self, t: float) -> float:
        """The latest show time (s) up to which every drone's colour stays what it is at
        ``t`` (``inf`` when it never changes again; ``t`` itself where one is fading)."""
        return math.inf if self._lights is None else self._lights.steady_until(t)


def _take_rows(interp: Interpolant, idx: np.ndarray) -> Interpolant:
    """The interpolant of values[:, idx] (per-drone keyframe tables)."""
    return make_interpolant(_KIND[type(interp)], interp.times, interp.values[:, idx])


_KIND: dict[type, str] = {MinJerk: "smooth", Linear: "linear", Step: "step", Spline: "spline"}


def compile_show(show: Show) -> CompiledShow:
    """Build the evaluator for a validated show."""
    return CompiledShow(show)
