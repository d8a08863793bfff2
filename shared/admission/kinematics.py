"""Dense sampling of the planned paths and the kinematic / energy rules over them.

Samples every ``sample_dt`` s from 0 to the show's duration, in chunks so memory
stays bounded (a chunk is (T_chunk, N, 3)), plus the keyframe samples of
:func:`keyframe_times`: the start of every formation and leader keyframe segment
(a linear segment's velocity is constant, so the speed rules see each one
exactly, however short; its ends are the path's corners, so the position rules
and separation see every vertex) and, for min-jerk segments, the instants of
peak speed and acceleration. Acceleration is the larger of the analytic value
and, on the regular grid, the mean acceleration magnitude over a 0.5 s window
(the velocity's total variation over the window's samples, keyframe samples
included, / window), so piecewise-linear imported paths, whose analytic
acceleration is zero, are still held to the limit, and a path that zigzags
within the window is held to every swing, not to its net velocity change.
Local frame x north, y east, z up; m, m/s, m/s².
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from shared.admission.findings import AdmissionConfig, Finding
from shared.admission.geofence import is_convex, signed_distance
from shared.admission.sampling import norm3, sample_pos_vel
from shared.admission.separation import SeparationCheck
from shared.admission.tracker import Worst
from shared.frames import F64
from shared.show.evaluate import CompiledShow
from shared.text import counted

__all__ = [
    "ACCEL_WINDOW",
    "Chunk",
    "away_from_homes",
    "check_kinematics",
    "iter_chunks",
    "keyframe_times",
]

ACCEL_WINDOW = 0.5
"""Window (s) of the mean-acceleration estimate."""

_CHUNK = 30
"""Samples per chunk: (30, N, 3) arrays stay in cache; a multiple of the separation window."""


@dataclass(frozen=True)
class Chunk:
    """Sampled states at times ts (T,): pos, vel (T, N, 3), acc magnitude (T, N)."""

    ts: F64
    pos: F64
    vel: F64
    acc: F64


_MINJERK_PEAKS = (0.5 - 3**0.5 / 6, 0.5, 0.5 + 3**0.5 / 6)
"""Fractions of a min-jerk segment where its speed (0.5) and acceleration peak."""


def _segment_times(interp: str, times: F64) -> F64:
    """Keyframe times of one interpolant, with the min-jerk peaks inside each segment."""
    if interp != "smooth" or len(times) < 2:
        return times
    t0, h = times[:-1], np.diff(times)
    inner = [t0 + f * h for f in _MINJERK_PEAKS]
    return np.concatenate([times, *inner])


def keyframe_times(cs: CompiledShow) -> F64:
    """Show times (s) the regular grid must not step over: see the module docstring.

    Formation keyframes (linear or min-jerk) and leader keyframes (min-jerk or
    spline knots); sorted, unique, within [0, duration].
    """
    show = cs.show
    ft = np.array([k.t for k in show.formations.keyframes], dtype=np.float64)
    lt = np.array([k.t for k in show.leader.keyframes], dtype=np.float64)
    ts = np.concatenate(
        [_segment_times(show.formations.interp, ft), _segment_times(show.leader.interp, lt)]
    )
    ts = np.unique(ts[(ts >= 0.0) & (ts <= cs.duration)])
    out: F64 = ts
    return out


def iter_chunks(cs: CompiledShow, dt: float, extra: F64 | None = None) -> Iterator[Chunk]:
    """Sample the compiled show every dt seconds (t = 0 .. duration inclusive).

    ``extra`` (sorted times, s): further samples merged in time order into the
    chunks (e.g. :func:`keyframe_times`); at those the acceleration is the analytic
    one (the 0.5 s mean is a property of the regular grid, whose windows take in the
    velocity of every extra sample within half a window of each grid sample).
    """
    n_t = int(np.floor(cs.duration / dt + 1e-9)) + 1
    # rounded so that grid times equal keyframe times written as decimals (0.1 · 3 → 0.3)
    ts_all = np.minimum(np.round(np.arange(n_t) * dt, 9), cs.duration)
    if ts_all[-1] < cs.duration:
        ts_all = np.append(ts_all, cs.duration)
    ex = np.empty(0) if extra is None else np.setdiff1d(extra, ts_all)
    ex = ex[(ex >= 0.0) & (ex <= cs.duration)]
    m = max(1, round(ACCEL_WINDOW / 2 / dt))
    for i0 in range(0, len(ts_all), _CHUNK):
        i1 = min(i0 + _CHUNK, len(ts_all))
        lo, hi = max(i0 - m, 0), min(i1 + m, len(ts_all))
        tw = ts_all[lo:hi]
        n_w = len(tw)
        # extra samples inside the windows (their velocities count in the mean) and
        # those the chunk itself reports, [e0, e1) of them
        w0 = int(np.searchsorted(ex, tw[0]))
        w1 = int(np.searchsorted(ex, tw[-1], side="right"))
        e0 = int(np.searchsorted(ex, ts_all[i0]))
        e1 = int(np.searchsorted(ex, ts_all[i1])) if i1 < len(ts_all) else len(ex)
        if w1 > w0:  # one evaluation for the grid and the extra samples
            te = ex[w0:w1]
            pos, vel, amag = sample_pos_vel(cs, np.concatenate([tw, te]))
            order = np.argsort(np.concatenate([tw, te]), kind="stable")
            v_seq = vel[order]
            rank = np.empty(len(order), dtype=np.intp)
            rank[order] = np.arange(len(order))
            g = rank[:n_w]  # where each grid sample sits in time order
            extra_s = (
                (ex[e0:e1], *(x[n_w + e0 - w0 : n_w + e1 - w0] for x in (pos, vel, amag)))
                if e1 > e0
                else None
            )
            pos, vel, amag = pos[:n_w], vel[:n_w], amag[:n_w]
        else:
            pos, vel, amag = sample_pos_vel(cs, tw)
            v_seq, g, extra_s = vel, np.arange(n_w), None
        # cumulative |Δv| along the samples in time order: a window's difference is the
        # velocity's total variation in it, so a velocity that swings back and forth
        # within the window (a zigzag) counts every swing instead of cancelling out
        cum = np.zeros((len(v_seq), cs.n))
        np.cumsum(norm3(np.diff(v_seq, axis=0)), axis=0, out=cum[1:])
        a, b = i0 - lo, i1 - lo
        k = np.arange(a, b)
        kp, km = np.minimum(k + m, n_w - 1), np.maximum(k - m, 0)
        span = np.maximum(tw[kp] - tw[km], 1e-9)
        mean_acc = (cum[g[kp]] - cum[g[km]]) / span[:, None]
        ch = Chunk(ts=tw[a:b], pos=pos[a:b], vel=vel[a:b], acc=np.maximum(amag[a:b], mean_acc))
        yield ch if extra_s is None else _merge(ch, *extra_s)


def _merge(ch: Chunk, te: F64, pos: F64, vel: F64, acc: F64) -> Chunk:
    """The chunk with the samples at times te (and their states) put in time order."""
    ts = np.concatenate([ch.ts, te])
    order = np.argsort(ts, kind="stable")
    return Chunk(
        ts=ts[order],
        pos=np.concatenate([ch.pos, pos])[order],
        vel=np.concatenate([ch.vel, vel])[order],
        acc=np.concatenate([ch.acc, acc])[order],
    )


def check_kinematics(cs: CompiledShow, cfg: AdmissionConfig) -> list[Finding]:
    """Speed, climb/descent, acceleration, altitude band, geofence, separation, energy."""
    lim = cs.show.limits
    rules: list[tuple[Worst, str, str, str]] = []

    def rule(
        rid: str, limit: float, what: str, unit: str, name: str, *, below: bool = False
    ) -> Worst:
        w = Worst(rid, limit, "error", below=below)
        rules.append((w, what, unit, name))
        return w

    def warn(rid: str, limit: float, what: str, unit: str, name: str) -> Worst:
        w = Worst(rid, limit, "warning")
        rules.append((w, what, unit, name))
        return w

    hr = cfg.headroom

    def share(name: str, limit: float, unit: str) -> str:
        # "80 % of limits.max_speed_xy (4 m/s)": the rule's own limit beside the share
        # of it that the finding's "= 3.2 m/s" gives
        return f"{hr * 100:.0f} % of {name} ({limit:.3g} {unit})"

    # (rule, field of limits, what the message says, unit): each an error at the limit and
    # a feasibility warning at the headroom share of it, errors listed first
    limited = [
        ("speed_xy", "max_speed_xy", "flies horizontally at", "m/s"),
        ("climb", "max_speed_up", "climbs at", "m/s"),
        ("descent", "max_speed_down", "descends at", "m/s"),
        ("accel", "max_accel", "accelerates at", "m/s²"),
    ]
    sxy, sup, sdn, acc = (
        rule(f"kinematics.{k}", getattr(lim, f), what, unit, f"limits.{f}")
        for k, f, what, unit in limited
    )
    hxy, hup, hdn, hac = (
        warn(
            f"feasibility.{k}",
            hr * getattr(lim, f),
            what,
            unit,
            share(f"limits.{f}", getattr(lim, f), unit),
        )
        for k, f, what, unit in limited
    )
    zmax = rule(
        "kinematics.altitude_max", lim.max_altitude, "is at altitude", "m", "limits.max_altitude"
    )
    zgnd = rule(
        "kinematics.below_ground",
        -cfg.ground_tolerance,
        "is at altitude",
        "m",
        "-ground_tolerance",
        below=True,
    )
    zmin = rule(
        "kinematics.altitude_min",
        lim.min_altitude,
        "flies away from the homes at altitude",
        "m",
        "limits.min_altitude",
        below=True,
    )
    fence = None
    poly = None
    if cs.show.geofence is not None:
        poly = np.asarray(cs.show.geofence.polygon, dtype=np.float64)
        convex = is_convex(poly)
        # tracked as the signed distance to the fence edge (m, positive inside), held
        # below the margin; the finding's wording is _fence_finding's
        fence = Worst("geofence.margin", cfg.geofence_margin, "error", below=True)
    sep = SeparationCheck(
        lim.min_separation, cfg.ground_height, cfg.max_pairs_reported, cfg.ground_spacing
    )
    n = cs.n
    first_air = np.full(n, np.inf)
    last_air = np.full(n, -np.inf)
    homes_xy = cs.homes[:, :2]
    home_tree = cKDTree(homes_xy) if lim.min_altitude > 0 else None
    for ch in iter_chunks(cs, cfg.sample_dt, keyframe_times(cs)):
        v = ch.vel
        vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
        vxy = np.hypot(vx, vy)  # no overflow in the squares of a huge speed
        nvz = -vz
        for w, val in (
            (sxy, vxy),
            (hxy, vxy),
            (sup, vz),
            (hup, vz),
            (sdn, nvz),
            (hdn, nvz),
            (acc, ch.acc),
            (hac, ch.acc),
        ):
            w.update(ch.ts, val)
        z = ch.pos[..., 2]
        zmax.update(ch.ts, z)
        zgnd.update(ch.ts, z)
        if home_tree is not None and z.min() < lim.min_altitude:
            low = away_from_homes(ch.pos, z, lim.min_altitude, homes_xy, home_tree, cfg)
            zmin.update(ch.ts, low)
        if fence is not None and poly is not None:
            fence.update(ch.ts, signed_distance(ch.pos[..., :2], poly, convex=convex))
        # windows of about 1 s (10 grid samples) whatever keyframe samples the chunk holds
        n_win = max(1, round((ch.ts[-1] - ch.ts[0]) / (10 * cfg.sample_dt)))
        sep.update(ch.ts, ch.pos, stride=-(-len(ch.ts) // n_win))
        air = z >= cfg.ground_height
        any_air = air.any(axis=0)
        if any_air.any():
            fi = np.argmax(air, axis=0)
            li = len(ch.ts) - 1 - np.argmax(air[::-1], axis=0)
            first_air = np.where(any_air, np.minimum(first_air, ch.ts[fi]), first_air)
            last_air = np.where(any_air, np.maximum(last_air, ch.ts[li]), last_air)
    out: list[Finding] = []
    errored = {w.rule.split(".", 1)[1] for w, *_ in rules if w.count and w.severity == "error"}
    for w, what, unit, name in rules:
        if w.severity == "warning" and w.rule.split(".", 1)[1] in errored:
            continue  # the error already says it
        f = w.finding(what, unit, name)
        if f is not None:
            out.append(f)
    if fence is not None:
        ff = _fence_finding(fence, cfg.geofence_margin)
        if ff is not None:
            out.append(ff)
    sf = sep.finding()
    if sf is not None:
        out.append(sf)
    out.extend(_energy(first_air, last_air, cfg))
    return out


def _fence_finding(w: Worst, margin: float) -> Finding | None:
    """The ``geofence.margin`` finding: the worst drone's place against the fence.

    Its ``value`` is that drone's signed distance to the fence edge (m; positive
    inside, negative outside), its ``limit`` the required margin inside (m).
    """

    def measured(d: float) -> str:
        if d < 0:
            return f"is outside the geofence by {-d:.3g} m"
        return f"is only {d:.3g} m inside the geofence"

    return w.finding(
        "", "m", f"where geofence_margin asks for {margin:.3g} m inside its edge", measured=measured
    )


def away_from_homes(
    pos: F64, z: F64, floor: float, homes_xy: F64, tree: cKDTree, cfg: AdmissionConfig
) -> F64:
    """Altitudes (T, N) where the drone is more than home_tolerance from every home, else inf.

    A drone may be low over any home (taking off, landing on its own or on another
    drone's home); only the samples below ``floor`` that are away from their own
    home are looked up in the tree of homes.
    """
    tol = cfg.home_tolerance
    cand = (z < floor) & (np.hypot(*(pos[..., :2] - homes_xy).transpose(2, 0, 1)) > tol)
    ti, di = np.nonzero(cand)
    if ti.size:
        d, _ = tree.query(pos[ti, di, :2], distance_upper_bound=tol * (1 + 1e-9) + 1e-12)
        near = np.asarray(d) <= tol
        cand[ti[near], di[near]] = False
    out: F64 = np.where(cand, z, np.inf)
    return out


def _energy(first_air: F64, last_air: F64, cfg: AdmissionConfig) -> list[Finding]:
    """Airborne time per drone (s) vs the battery endurance (s)."""
    flown = np.where(np.isfinite(first_air), last_air - first_air, 0.0)
    if not flown.size:
        return []
    k = int(np.argmax(flown))
    worst = float(flown[k])
    lim = cfg.battery_endurance
    if worst > lim:
        sev, cmp, limit = "error", "battery_endurance", lim
    elif worst > cfg.battery_reserve * lim:
        sev, cmp, limit = (
            "warning",
            f"{cfg.battery_reserve * 100:.0f} % of battery_endurance ({lim:.1f} s)",
            (cfg.battery_reserve * lim),
        )
    else:
        return []
    over = flown > limit
    return [
        Finding(
            severity="error" if sev == "error" else "warning",
            rule="energy.flight_time",
            message=(
                f"drone {k + 1} is airborne {worst:.1f} s, above {cmp} = {limit:.1f} s "
                f"({counted(int(over.sum()), 'drone')} over)"
            ),
            drones=(np.flatnonzero(over)[:20] + 1).tolist(),
            t=round(float(last_air[k]), 3),
            value=round(worst, 3),
            limit=round(limit, 3),
            count=int(over.sum()),
        )
    ]
