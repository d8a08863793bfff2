"""Dense sampling of the planned paths and the kinematic / energy rules over them.

Samples every ``sample_dt`` s from 0 to the show's duration, in chunks so memory
stays bounded (a chunk is (T_chunk, N, 3)). Acceleration is the larger of the
analytic value and the mean acceleration over a 0.5 s window (velocity
difference / window), so piecewise-linear imported paths, whose analytic
acceleration is zero, are still held to the limit. Local frame x north, y east,
z up; m, m/s, m/s².
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from shared.admission.findings import AdmissionConfig, Finding
from shared.admission.geofence import is_convex, signed_distance
from shared.admission.sampling import norm3, sample_pos_vel
from shared.admission.separation import SeparationCheck
from shared.admission.tracker import Worst
from shared.frames import F64
from shared.show.evaluate import CompiledShow

__all__ = ["ACCEL_WINDOW", "Chunk", "check_kinematics", "iter_chunks"]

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


def iter_chunks(cs: CompiledShow, dt: float) -> Iterator[Chunk]:
    """Sample the compiled show every dt seconds (t = 0 .. duration inclusive)."""
    n_t = int(np.floor(cs.duration / dt + 1e-9)) + 1
    ts_all = np.minimum(np.arange(n_t) * dt, cs.duration)
    if ts_all[-1] < cs.duration:
        ts_all = np.append(ts_all, cs.duration)
    m = max(1, round(ACCEL_WINDOW / 2 / dt))
    for i0 in range(0, len(ts_all), _CHUNK):
        i1 = min(i0 + _CHUNK, len(ts_all))
        lo, hi = max(i0 - m, 0), min(i1 + m, len(ts_all))
        tw = ts_all[lo:hi]
        pos, vel, amag = sample_pos_vel(cs, tw)
        a, b = i0 - lo, i1 - lo
        k = np.arange(a, b)
        kp, km = np.minimum(k + m, len(tw) - 1), np.maximum(k - m, 0)
        span = np.maximum(tw[kp] - tw[km], 1e-9)
        if a >= m and b + m <= len(tw):  # no clipping at the ends: plain slices
            dv = vel[a + m : b + m] - vel[a - m : b - m]
        else:
            dv = vel[kp] - vel[km]
        mean_acc = norm3(dv) / span[:, None]
        yield Chunk(ts=tw[a:b], pos=pos[a:b], vel=vel[a:b], acc=np.maximum(amag[a:b], mean_acc))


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
    sxy = rule(
        "kinematics.speed_xy",
        lim.max_speed_xy,
        "flies horizontally at",
        "m/s",
        "limits.max_speed_xy",
    )
    sup = rule("kinematics.climb", lim.max_speed_up, "climbs at", "m/s", "limits.max_speed_up")
    sdn = rule(
        "kinematics.descent", lim.max_speed_down, "descends at", "m/s", "limits.max_speed_down"
    )
    acc = rule("kinematics.accel", lim.max_accel, "accelerates at", "m/s²", "limits.max_accel")
    hxy = warn(
        "feasibility.speed_xy",
        hr * lim.max_speed_xy,
        "flies horizontally at",
        "m/s",
        f"{hr:.0%} of limits.max_speed_xy",
    )
    hup = warn(
        "feasibility.climb",
        hr * lim.max_speed_up,
        "climbs at",
        "m/s",
        f"{hr:.0%} of limits.max_speed_up",
    )
    hdn = warn(
        "feasibility.descent",
        hr * lim.max_speed_down,
        "descends at",
        "m/s",
        f"{hr:.0%} of limits.max_speed_down",
    )
    hac = warn(
        "feasibility.accel",
        hr * lim.max_accel,
        "accelerates at",
        "m/s²",
        f"{hr:.0%} of limits.max_accel",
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
        "flies away from home at altitude",
        "m",
        "limits.min_altitude",
        below=True,
    )
    fence = None
    poly = None
    if cs.show.geofence is not None:
        poly = np.asarray(cs.show.geofence.polygon, dtype=np.float64)
        convex = is_convex(poly)
        fence = rule(
            "geofence.margin",
            cfg.geofence_margin,
            "is inside the geofence by",
            "m",
            "geofence_margin (negative = outside)",
            below=True,
        )
    sep = SeparationCheck(lim.min_separation, cfg.ground_height, cfg.max_pairs_reported)
    n = cs.n
    first_air = np.full(n, np.inf)
    last_air = np.full(n, -np.inf)
    homes_xy = cs.homes[:, :2]
    for ch in iter_chunks(cs, cfg.sample_dt):
        v = ch.vel
        vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
        vxy = np.sqrt(vx * vx + vy * vy)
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
        if lim.min_altitude > 0:
            away = np.hypot(*(ch.pos[..., :2] - homes_xy).transpose(2, 0, 1)) > cfg.home_tolerance
            zmin.update(ch.ts, np.where(away, z, np.inf))
        if fence is not None and poly is not None:
            fence.update(ch.ts, signed_distance(ch.pos[..., :2], poly, convex=convex))
        sep.update(ch.ts, ch.pos)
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
    sf = sep.finding()
    if sf is not None:
        out.append(sf)
    out.extend(_energy(first_air, last_air, cfg))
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
            f"{cfg.battery_reserve:.0%} of battery_endurance",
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
                f"({int(over.sum())} drones over)"
            ),
            drones=(np.flatnonzero(over)[:20] + 1).tolist(),
            t=round(float(last_air[k]), 3),
            value=round(worst, 3),
            limit=round(limit, 3),
            count=int(over.sum()),
        )
    ]
