"""Scoring the flown paths (the SITL's true states) with the fast rehearsal's keys.

Everything here is pure: arrays and times in, a report dict out. Times are show time
[s] (UTC minus the start time); positions local x north, y east, z up [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.show.evaluate import CompiledShow
from shared.show.model import Show
from shared.show.reference import AIR_FLOOR_M
from shared.topology import build_graph
from sim.rehearsal import AIRBORNE_Z, planned_separation
from sim.rehearsal.metrics import (
    ErrorStats,
    SeparationTracker,
    min_altitude_away,
    outside_fence,
    round_down,
    round_up,
)

__all__ = [
    "AIR_FLOOR_M",
    "Track",
    "airborne_errors",
    "footprint",
    "path_errors",
    "score_track",
    "scored_mask",
]

ACCEL_WINDOW_S = 0.2  # s, the shortest interval accelerations are measured over


@dataclass(frozen=True)
class Track:
    """Recorded true states: ``t`` show time (T,), ``pos``/``vel`` (T, N, 3), ``armed`` (T, N)."""

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    armed: np.ndarray


def footprint(cs: CompiledShow) -> tuple[tuple[float, float], tuple[float, float]]:
    """Horizontal box (m) the show visits (sampled every ~2 s) in the SITL's north-aligned
    frame: the turbulence's extent."""
    ts = np.linspace(0.0, cs.duration, max(2, int(cs.duration / 2.0)))
    p = cs.axes.to_north(cs.sample(ts).pos)[..., :2].reshape(-1, 2)
    lo, hi = p.min(axis=0), p.max(axis=0)
    return (float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1]))


def _alive_mask(t: np.ndarray, n: int, dead_from: dict[int, float]) -> np.ndarray:
    """(T, N) True where the drone's agent was still running (rows = slot - 1)."""
    alive = np.ones((t.size, n), dtype=bool)
    for row, t_dead in dead_from.items():
        alive[t >= t_dead, row] = False
    return alive


def scored_mask(
    t: np.ndarray,
    planned: np.ndarray,
    *,
    settle_s: float,
    end_s: float,
    floor_m: float = AIR_FLOOR_M,
) -> np.ndarray:
    """(T, N) True where a sample counts as tracking (and formation) error: show time
    ``t`` [s] within [settle_s, end_s] and the plan ``planned`` (T, N, 3) [m, z up] at or
    above ``floor_m``. Below the floor take-off and touchdown are the autopilot's (the
    agent holds the floor), so a landing is not a tracking error. The one rule every
    wire figure of the errors uses: the report's, the faults' and the fast comparison's."""
    win = (t >= settle_s) & (t <= end_s)
    return (planned[..., 2] >= floor_m) & win[:, None]


def score_track(
    show: Show,
    cs: CompiledShow,
    tr: Track,
    *,
    settle_s: float = 2.0,
    end_s: float | None = None,
    dead_from: dict[int, float] | None = None,
    floor_m: float = AIR_FLOOR_M,
) -> dict[str, Any]:
    """The fast rehearsal's metrics over ``tr``: tracking and formation errors over
    [settle_s, end_s] show time (``end_s`` [s]: the show's duration, or earlier for a run
    interrupted then: what followed was the landing, not the show; the report's
    ``window_s``), the safety figures (separation, geofence and altitude
    breaches, speeds, acceleration, minimum altitude) over every sample from the start
    to the end of the recording, since the flight goes on after the show's end: the
    landing, and a drone held by its failsafe (a killed agent) that lands after it.

    Tracking and formation errors are scored where the plan is at or above the
    agents' take-off floor ``floor_m``: below it take-off and touchdown are the
    autopilot's (the agent holds the floor), so a drone hovering at 1.5 m over a
    plan still on the ground is not a tracking error. Drones whose agent was
    stopped (``dead_from``: row → show time) are left out of the tracking and
    formation errors from then on; separation counts every drone.
    """
    dur = float(show.duration)
    end = dur if end_s is None else max(0.0, min(float(end_s), dur))
    keep = (tr.t >= 0.0) & (tr.t <= dur)
    t, pos, vel = tr.t[keep], tr.pos[keep].astype(np.float64), tr.vel[keep].astype(np.float64)
    n = cs.n
    ref = cs.sample(t).pos if t.size else np.zeros((0, n, 3))
    alive = _alive_mask(t, n, dead_from or {})
    track, form = path_errors(
        show, cs, t, pos, ref, settle_s=settle_s, end_s=end, alive=alive, floor_m=floor_m
    )
    # The safety figures: from the start to the last sample (every vehicle down).
    flight = tr.t >= 0.0
    t, pos, vel = tr.t[flight], tr.pos[flight].astype(np.float64), tr.vel[flight].astype(np.float64)
    min_sep = (math.inf, -1, -1, 0.0)
    sep_violations = fence_breaches = alt_breaches = 0
    fence = None if show.geofence is None else np.asarray(show.geofence.polygon, dtype=np.float64)
    last_breach = -math.inf
    # Every recorded sample, and the closest approach along the straight moves between
    # them, as the fast rehearsal sweeps its control steps (a pair counts unless both
    # drones are on the ground); breaches at 5 Hz, as there.
    sweep = SeparationTracker()
    for k in range(t.size):
        p = pos[k]
        air = p[:, 2] > AIRBORNE_Z
        d, i, j, f = sweep.sweep(p, air)
        if d < min_sep[0]:
            t0 = float(t[k - 1]) if k else float(t[k])
            min_sep = (d, i, j, t0 + f * (float(t[k]) - t0))
        if d < show.limits.min_separation:
            sep_violations += 1
        if t[k] - last_breach < 0.2 - 1e-6:
            continue
        last_breach = t[k]
        if fence is not None:
            fence_breaches += outside_fence(p[air, :2], fence)
        alt_breaches += int((p[:, 2] > show.limits.max_altitude).sum())
    low = min_altitude_away(pos, cs.homes)  # the fast rehearsal's rule, every sample
    vxy = np.hypot(vel[..., 0], vel[..., 1]) if t.size else np.zeros(1)
    max_acc = 0.0
    # Telemetry velocities arrive with jitter (and the odd pair only milliseconds
    # apart): differentiate over >= ACCEL_WINDOW_S, as a 0.2 s accelerometer
    # average would, so a timing artefact is not reported as a 20 m/s² manoeuvre.
    picks = _spaced(t, ACCEL_WINDOW_S)
    if picks.size > 1:
        tp, pp, vp = t[picks], pos[picks], vel[picks]
        dt = np.diff(tp)[:, None]
        flying = (pp[1:, :, 2] > AIRBORNE_Z) & (pp[:-1, :, 2] > AIRBORNE_Z)
        acc = np.linalg.norm(np.diff(vp, axis=0), axis=-1) / dt
        if flying.any():
            max_acc = float(acc[flying].max())
    planned = planned_separation(cs).distance
    return {
        "tracking_error_m": track,
        "formation_error_m": form,
        # minima rounded down and maxima up, as the fast rehearsal's
        "min_separation_m": None if math.isinf(min_sep[0]) else round_down(min_sep[0], 4),
        "min_separation_pair": [min_sep[1] + 1, min_sep[2] + 1],
        "min_separation_t_s": round(min_sep[3], 2),
        "planned_min_separation_m": None if math.isinf(planned) else round_down(planned, 4),
        "separation_limit_m": show.limits.min_separation,
        "separation_violations": sep_violations,
        "geofence_breaches": fence_breaches,
        "altitude_breaches": alt_breaches,
        "window_s": [settle_s, round(end, 2)],
        "max_speed_xy_mps": round_up(float(vxy.max()), 3) if t.size else 0.0,
        "max_climb_mps": round_up(float(vel[..., 2].max()), 3) if t.size else 0.0,
        "max_descent_mps": round_up(float(-vel[..., 2].min()), 3) if t.size else 0.0,
        "max_accel_mps2": round_up(max_acc, 3),
        "max_altitude_m": round_up(float(pos[..., 2].max()), 3) if t.size else 0.0,
        "min_altitude_m": None if math.isinf(low) else round_down(low, 3),
    }


def path_errors(
    show: Show,
    cs: CompiledShow,
    t: np.ndarray,
    pos: np.ndarray,
    planned: np.ndarray,
    *,
    settle_s: float,
    end_s: float,
    alive: np.ndarray | None = None,
    floor_m: float = AIR_FLOOR_M,
) -> tuple[dict[str, float], dict[str, float]]:
    """Tracking and formation error summaries [m] of flown ``pos`` against ``planned``
    (both (T, N, 3), show frame) at show times ``t`` [s], over ``scored_mask`` and, when
    given, ``alive`` (T, N). Formation error: the difference of two neighbours' tracking
    errors, per edge of the show's graph, where both are scored. The wire run and the
    fast rehearsal of the same show are scored by this one rule."""
    scored = scored_mask(t, planned, settle_s=settle_s, end_s=end_s, floor_m=floor_m)
    if alive is not None:
        scored &= alive
    edges = build_graph(show.topology, cs.homes, cs.leader(0.0).pos).edges
    track, form = ErrorStats(), ErrorStats()
    err = pos.astype(np.float64) - planned.astype(np.float64)
    track.add(np.linalg.norm(err, axis=-1)[scored])
    if edges.size:
        de = np.linalg.norm(err[:, edges[:, 0]] - err[:, edges[:, 1]], axis=-1)
        form.add(de[scored[:, edges[:, 0]] & scored[:, edges[:, 1]]])
    return track.summary(), form.summary()


def _spaced(t: np.ndarray, min_dt: float) -> np.ndarray:
    """Indices of samples at least ``min_dt`` apart (greedy from the first)."""
    out: list[int] = []
    last = -math.inf
    for k, tk in enumerate(t):
        if tk - last >= min_dt:
            out.append(k)
            last = float(tk)
    return np.asarray(out, dtype=np.int64)


def airborne_errors(
    t: np.ndarray,
    pos: np.ndarray,
    planned: np.ndarray,
    *,
    settle_s: float = 2.0,
    end_s: float = math.inf,
    floor_m: float = AIR_FLOOR_M,
    alive: np.ndarray | None = None,
) -> dict[str, float]:
    """Tracking error [m] where the plan is airborne (``scored_mask``: planned z ≥
    ``floor_m``, settle_s ≤ t ≤ end_s show time [s]).

    The like-for-like comparison: below the floor the agent flies the autopilot's own
    takeoff and landing (its documented policy) while the fast rehearsal follows the
    plan down to the ground, so only the airborne part is comparable.
    """
    m = scored_mask(t, planned, settle_s=settle_s, end_s=end_s, floor_m=floor_m)
    if alive is not None:
        m &= alive
    e = np.linalg.norm(pos.astype(np.float64) - planned.astype(np.float64), axis=-1)[m]
    s = ErrorStats()
    s.add(e)
    return s.summary()
