"""Streaming per-step statistics of a rehearsal: errors and fleet maxima buffered for a
batch of steps and reduced once per batch, and CPU time per phase."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from shared.control.gains import CommandLimits
from sim.rehearsal.metrics import ErrorStats, min_altitude_away
from sim.rehearsal.planned import AIRBORNE_Z

__all__ = ["ErrorRows", "Laps", "StepStats", "fleet_rows"]


def fleet_rows(rows: int, n: int) -> np.ndarray:
    """(rows, N, 3) zeros whose (N, 3) rows are column-major, like the plant's state."""
    out: np.ndarray = np.zeros((rows, 3, n)).transpose(0, 2, 1)
    return out


class ErrorRows:
    """Tracking and formation errors of ``rows`` steps, reduced per batch: each step
    stores x − r (one copy); norms, the per-edge differences and the histograms run
    once per batch."""

    def __init__(self, n: int, rows: int, edges: np.ndarray) -> None:
        self.err = fleet_rows(rows, n)
        self.rows, self.j = rows, 0
        self.a, self.b = edges[:, 0].copy(), edges[:, 1].copy()
        self.track, self.form = ErrorStats(), ErrorStats()

    def add(self, pos: np.ndarray, ref_pos: np.ndarray) -> None:
        if self.j == self.rows:
            self.flush()
        np.subtract(pos, ref_pos, out=self.err[self.j])
        self.j += 1

    def flush(self) -> None:
        j = self.j
        if not j:
            return
        et = self.err[:j].transpose(0, 2, 1)  # (j, 3, N), contiguous along the drones
        self.track.add(np.sqrt(np.einsum("bjn,bjn->bn", et, et)))
        if self.a.size:
            # (x_i − r_i) − (x_j − r_j) per edge (i, j), gathered along the drone axis.
            de = et.take(self.a, axis=2)
            de -= et.take(self.b, axis=2)
            self.form.add(np.sqrt(np.einsum("bje,bje->be", de, de)))
        self.j = 0


class StepStats:
    """Per-step fleet maxima (speed, climb, descent, altitude, acceleration) and the
    command's total variation, buffered for ``rows`` steps and reduced per batch."""

    def __init__(self, n: int, rows: int, dt: float, homes: np.ndarray, lim: CommandLimits) -> None:
        self.dt, self.rows, self.lim = dt, rows, lim
        self.vel = fleet_rows(rows + 1, n)  # row 0: the step before the batch
        self.z = np.zeros((rows + 1, n))
        self.pos = fleet_rows(rows, n)
        self.homes = homes
        self.home_tree = cKDTree(np.ascontiguousarray(homes[:, :2]))
        self.alt_min = math.inf  # lowest altitude away from every home
        self.cmd = fleet_rows(rows + 1, n)
        self.cmd_scored = np.zeros(rows + 1, dtype=bool)  # the row's step inside the window
        self.ref_vel = fleet_rows(rows + 1, n)  # the plan's velocity at each command row
        self.cmd_ticks = self.ticks_at_limit = 0  # drone-steps scored, at a speed limit
        self.cmd_steps = self.accel_over = 0  # command steps scored, over max_accel·dt
        self.j = self.jc = 0  # rows filled (state, command) after row 0
        self.have_prev = self.have_prev_cmd = False
        self.max_speed_xy = self.max_up = self.max_down = self.max_acc = 0.0
        self.alt_max = -math.inf
        self.cmd_tv = 0.0

    def add(self, pos: np.ndarray, vel: np.ndarray) -> None:
        if self.j == self.rows:
            self.flush()
        self.pos[self.j] = pos
        self.j += 1
        self.vel[self.j] = vel
        self.z[self.j] = pos[:, 2]

    def add_cmd(self, vc: np.ndarray, scored: bool, ref_vel: np.ndarray) -> None:
        if self.jc == self.rows:
            self._flush_cmd()
        self.jc += 1
        self.cmd[self.jc] = vc
        self.cmd_scored[self.jc] = scored
        if scored:
            self.ref_vel[self.jc] = ref_vel

    def flush(self) -> None:
        j = self.j
        if j:
            v, z = self.vel[1 : j + 1], self.z[1 : j + 1]
            vx, vy = v[..., 0], v[..., 1]
            vxy2 = vx * vx
            vxy2 += vy * vy
            self.max_speed_xy = max(self.max_speed_xy, math.sqrt(float(vxy2.max())))
            self.max_up = max(self.max_up, float(v[..., 2].max()))
            self.max_down = max(self.max_down, float(-v[..., 2].min()))
            self.alt_max = max(self.alt_max, float(z.max()))
            low = min_altitude_away(self.pos[:j], self.homes, self.alt_min, self.home_tree)
            self.alt_min = min(self.alt_min, low)
            s = 0 if self.have_prev else 1
            if j > s:
                flying = self.z[s : j + 1] > AIRBORNE_Z
                both = flying[1:] & flying[:-1]
                if both.any():
                    dv = self.vel[s + 1 : j + 1] - self.vel[s:j]
                    dv2 = np.einsum("bnj,bnj->bn", dv, dv)
                    np.copyto(dv2, 0.0, where=~both)
                    self.max_acc = max(self.max_acc, math.sqrt(float(dv2.max())) / self.dt)
            self.vel[0], self.z[0] = self.vel[j], self.z[j]
            self.have_prev, self.j = True, 0
        self._flush_cmd()

    def _flush_cmd(self) -> None:
        j = self.jc
        if j:
            s = 0 if self.have_prev_cmd else 1
            if j > s:
                dc = self.cmd[s + 1 : j + 1] - self.cmd[s:j]
                step = np.sqrt(np.einsum("bnj,bnj->bn", dc, dc))
                self.cmd_tv += float(step.sum())
                scored = self.cmd_scored[s + 1 : j + 1]
                if scored.any():
                    over = step[scored] > self.lim.max_accel * self.dt + 1e-9
                    self.accel_over += int(np.count_nonzero(over))
                    self.cmd_steps += over.size
            scored = self.cmd_scored[1 : j + 1]
            if scored.any():
                at = self._at_limit(self.cmd[1 : j + 1][scored])
                # a plan that itself asks for the limit (admission's finding) is no sign of
                # a loop saturating: only ticks whose plan is inside the limits count
                at &= ~self._at_limit(self.ref_vel[1 : j + 1][scored])
                self.ticks_at_limit += int(np.count_nonzero(at))
                self.cmd_ticks += at.size
            self.cmd[0], self.cmd_scored[0] = self.cmd[j], self.cmd_scored[j]
            self.have_prev_cmd, self.jc = True, 0

    def _at_limit(self, c: np.ndarray) -> np.ndarray:
        """(rows, N) mask of the velocities ``c`` (rows, N, 3) at or past a speed limit:
        for a command, the horizontal, climb or descent clip active (to 1 ppm)."""
        lim, tol = self.lim, 1.0 - 1e-6
        vx, vy, vz = c[..., 0], c[..., 1], c[..., 2]
        at: np.ndarray = vx * vx + vy * vy >= (tol * lim.max_speed_xy) ** 2
        at |= vz >= tol * lim.max_speed_up
        at |= vz <= -tol * lim.max_speed_down
        return at


class Laps:
    """CPU time per phase into ``phases`` (nothing at all when it is None)."""

    def __init__(self, phases: dict[str, float] | None, clock: Callable[[], float] | None) -> None:
        self.phases, self.clock = phases, clock
        self.t = clock() if clock is not None else 0.0

    def start(self) -> None:
        if self.clock is not None:
            self.t = self.clock()

    def __call__(self, name: str) -> None:
        if self.clock is not None and self.phases is not None:
            now = self.clock()
            self.phases[name] = self.phases.get(name, 0.0) + now - self.t
            self.t = now
