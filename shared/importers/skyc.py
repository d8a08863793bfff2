"""Skybrush compiled shows (``.skyc``) → skyform tracks.

A ``.skyc`` is a ZIP whose ``show.json`` holds ``swarm.drones[].settings``
with ``home``, ``trajectory`` (``version`` 1, ``points`` =
``[[t, [x, y, z], [control points…]], …]``, t in s after ``takeoffTime``;
the control points of a point belong to the Bézier segment that *ends* there,
0/1/2 of them for a linear/quadratic/cubic segment; two points at one time must
be one place — a jump is rejected naming the drone and time), ``lights`` (``version`` 1,
base64 bytecode, see :mod:`shared.importers.lights`), optional ``landAt``;
``settings.validation`` limits and ``settings.geofence``; frame NWU (x north,
y west, z up), which maps to the local frame as (x, −y, z).

Paths are sampled every ``dt`` s plus at every segment end; the converted
(thinned, piecewise-linear) path is then measured against the Bézier curve
at ten times that rate (:func:`max_path_error`).
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from typing import Any

import numpy as np

from shared.errors import ShowError
from shared.frames import F64
from shared.importers.lights import LightTrack, decode_light_program
from shared.importers.tracks import Tracks
from shared.importers.zipsafe import read_zip

__all__ = ["BezierPath", "parse_skyc", "read_skyc_json"]

MAX_DRONES = 20_000
MAX_POINTS_PER_DRONE = 1_000_000
JUMP_TOLERANCE = 1e-3
"""Two trajectory points at one time may differ by at most this much (m): else a jump."""


def _num(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ShowError("expected a number", where=where, why=f"got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise ShowError("number is not finite", where=where, why=f"got {v!r}")
    return f


def _vec(v: Any, where: str, n: int = 3) -> list[float]:
    if not isinstance(v, list) or len(v) != n:
        raise ShowError(f"expected a list of {n} numbers", where=where)
    return [_num(x, f"{where}[{i}]") for i, x in enumerate(v)]


class BezierPath:
    """One drone's trajectory in show time (s), NWU metres, with evaluation."""

    def __init__(self, traj: Any, where: str, drone: int = 1) -> None:
        """``drone``: its slot (1..N), named in errors."""
        if not isinstance(traj, dict):
            raise ShowError("trajectory must be an object", where=where)
        if traj.get("version", 1) != 1:
            raise ShowError(
                "unsupported trajectory version",
                where=f"{where}.version",
                why=f"got {traj.get('version')!r}, expected 1",
            )
        pts = traj.get("points")
        if not isinstance(pts, list) or not pts:
            raise ShowError(
                "trajectory has no points",
                where=f"{where}.points",
                why="expected a non-empty list of [t, [x, y, z], [controls]]",
            )
        if len(pts) > MAX_POINTS_PER_DRONE:
            raise ShowError(
                "trajectory too long",
                where=f"{where}.points",
                why=f"{len(pts)} > {MAX_POINTS_PER_DRONE}",
            )
        t0 = _num(traj.get("takeoffTime", 0.0), f"{where}.takeoffTime")
        self.t: list[float] = []
        self.p: list[list[float]] = []
        self.ctrl: list[list[list[float]]] = []
        for k, item in enumerate(pts):
            w = f"{where}.points[{k}]"
            if not isinstance(item, list) or len(item) not in (2, 3):
                raise ShowError("expected [t, [x, y, z], [control points]]", where=w)
            t = t0 + _num(item[0], f"{w}[0]")
            if self.t and t < self.t[-1]:
                raise ShowError(
                    "trajectory times go backwards",
                    where=f"{w}[0]",
                    why=f"{t - t0} after {self.t[-1] - t0}",
                )
            ctrl = item[2] if len(item) == 3 else []
            if not isinstance(ctrl, list) or len(ctrl) > 2:
                raise ShowError("at most 2 control points per segment", where=f"{w}[2]")
            p = _vec(item[1], f"{w}[1]")
            if self.t and t == self.t[-1] and math.dist(p, self.p[-1]) > JUMP_TOLERANCE:
                raise ShowError(
                    f"drone {drone} is at two places at t = {t - t0:g} s",
                    where=f"{w}[0]",
                    why=(
                        f"points[{k - 1}] and points[{k}] share the time but are "
                        f"{math.dist(p, self.p[-1]):.3f} m apart (an instant jump)"
                    ),
                )
            self.t.append(t)
            self.p.append(p)
            self.ctrl.append([_vec(c, f"{w}[2][{j}]") for j, c in enumerate(ctrl)])
        self.ta = np.asarray(self.t)

    def breaks(self) -> F64:
        return self.ta

    def __call__(self, ts: F64) -> F64:
        """Positions (T, 3) NWU at show times ts (T,); held before the start / after the end."""
        out = np.empty((len(ts), 3))
        ta = self.ta
        seg = np.searchsorted(ta, ts, side="right")  # point index that ends the segment
        out[seg == 0] = self.p[0]
        out[seg >= len(ta)] = self.p[-1]
        for k in np.unique(seg[(seg > 0) & (seg < len(ta))]):
            m = seg == k
            a, b = np.asarray(self.p[k - 1]), np.asarray(self.p[k])
            h = ta[k] - ta[k - 1]
            u = (
                np.clip((ts[m] - ta[k - 1]) / h, 0.0, 1.0)[:, None]
                if h > 0
                else np.ones((int(m.sum()), 1))
            )
            cps = [a, *(np.asarray(c) for c in self.ctrl[k]), b]
            out[m] = _bezier(cps, u)
        return out


def _bezier(cps: list[F64], u: F64) -> F64:
    """De Casteljau evaluation of the Bézier with control points cps at u (T, 1) ∈ [0, 1]."""
    pts = [np.broadcast_to(c, (len(u), 3)) for c in cps]
    while len(pts) > 1:
        pts = [(1 - u) * pts[i] + u * pts[i + 1] for i in range(len(pts) - 1)]
    res: F64 = np.array(pts[0])
    return res


def read_skyc_json(data: bytes, source: str) -> Any:
    """show.json from a .skyc archive, decoded."""
    files = read_zip(data, source, wanted={"show.json"})
    if "show.json" not in files:
        raise ShowError(
            "no show.json in the .skyc archive",
            where=source,
            why="a .skyc is a ZIP with show.json at its root",
        )
    try:
        return json.loads(files["show.json"])
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ShowError(
            "show.json is not valid JSON", where=f"{source}: show.json", why=str(exc)
        ) from None


def _nwu_to_local(p: F64) -> F64:
    out = np.array(p, dtype=np.float64, copy=True)
    out[..., 1] = -out[..., 1]
    return out


def parse_skyc(obj: Any, source: str, dt: float = 0.05) -> tuple[Tracks, list[BezierPath]]:
    """The show.json object → dense local-frame tracks (and the Bézier paths, for checks)."""
    if not isinstance(obj, dict):
        raise ShowError("show.json must be a JSON object", where=source)
    swarm = obj.get("swarm")
    drones = swarm.get("drones") if isinstance(swarm, dict) else None
    if not isinstance(drones, list) or not drones:
        raise ShowError(
            "show.json lists no drones",
            where=f"{source}: swarm.drones",
            why="expected a non-empty list",
        )
    if len(drones) > MAX_DRONES:
        raise ShowError(
            "too many drones", where=f"{source}: swarm.drones", why=f"{len(drones)} > {MAX_DRONES}"
        )
    paths: list[BezierPath] = []
    light_code: list[bytes | None] = []
    for i, d in enumerate(drones):
        w = f"{source}: swarm.drones[{i}].settings"
        st = d.get("settings") if isinstance(d, dict) else None
        if not isinstance(st, dict):
            raise ShowError("drone has no settings object", where=w)
        paths.append(BezierPath(st.get("trajectory"), f"{w}.trajectory", i + 1))
        if "home" in st:
            _vec(st["home"], f"{w}.home")
        light_code.append(_light_bytes(st.get("lights"), f"{w}.lights"))
    end = max(float(p.ta[-1]) for p in paths)
    if end <= 0:
        raise ShowError("show has zero duration", where=f"{source}: swarm.drones[].trajectory")
    brk = np.unique(np.concatenate([p.ta for p in paths]))
    ts = np.unique(np.concatenate([np.arange(0.0, end, dt), brk[brk >= 0], [0.0, end]]))
    pos = np.empty((len(ts), len(paths), 3))
    for i, p in enumerate(paths):
        pos[:, i] = p(ts)
    tracks = Tracks(ts=ts, pos=_nwu_to_local(pos), name=_title(obj, source))
    tracks.limits = _limits(obj, source)
    tracks.geofence = _geofence(obj, source)
    tracks.origin = _origin(obj)
    if any(c is not None for c in light_code):
        lights: list[LightTrack] = []
        skipped: dict[str, int] = {}
        for i, c in enumerate(light_code):
            tr = decode_light_program(c or b"", end, f"{source}: swarm.drones[{i}].lights")
            lights.append(tr)
            for k, v in tr.skipped.items():
                skipped[k] = skipped.get(k, 0) + v
        tracks.lights = lights
        if skipped:
            tracks.notes.append(
                "light opcodes skipped: "
                + ", ".join(f"{k} ×{v}" for k, v in sorted(skipped.items()))
            )
    return tracks, paths


def _light_bytes(lights: Any, where: str) -> bytes | None:
    if lights is None:
        return None
    if not isinstance(lights, dict) or not isinstance(lights.get("data", ""), str):
        raise ShowError("lights must be {version: 1, data: base64}", where=where)
    if lights.get("version", 1) != 1:
        raise ShowError("unsupported light program version", where=f"{where}.version")
    try:
        return base64.b64decode(lights.get("data", ""), validate=True)
    except (binascii.Error, ValueError) as exc:
        raise ShowError(
            "light program is not valid base64", where=f"{where}.data", why=str(exc)
        ) from None


def _title(obj: dict[str, Any], source: str) -> str:
    meta = obj.get("meta")
    title = meta.get("title") if isinstance(meta, dict) else None
    name = title if isinstance(title, str) and title.strip() else source.rsplit("/", 1)[-1]
    clean = "".join(ch for ch in name if ch.isprintable()).strip()
    return clean[:200] or "imported show"


_LIMIT_KEYS = {
    "minDistance": "min_separation",
    "maxVelocityXY": "max_speed_xy",
    "maxVelocityZ": "max_speed_up",
    "maxVelocityZDescent": "max_speed_down",
    "maxAcceleration": "max_accel",
    "maxAltitude": "max_altitude",
}


def _limits(obj: dict[str, Any], source: str) -> dict[str, float]:
    st = obj.get("settings")
    val = st.get("validation") if isinstance(st, dict) else None
    if not isinstance(val, dict):
        return {}
    out: dict[str, float] = {}
    for k, ours in _LIMIT_KEYS.items():
        if k in val:
            out[ours] = _num(val[k], f"{source}: settings.validation.{k}")
    if "max_speed_up" in out and "max_speed_down" not in out:
        out["max_speed_down"] = out["max_speed_up"]
    return out


def _geofence(obj: dict[str, Any], source: str) -> list[tuple[float, float]] | None:
    st = obj.get("settings")
    gf = st.get("geofence") if isinstance(st, dict) else None
    if not isinstance(gf, dict):
        return None
    polys = gf.get("polygons")
    if not isinstance(polys, list) or not polys:
        return None
    inc = [p for p in polys if isinstance(p, dict) and p.get("isInclusion", True)]
    if not inc:
        return None
    w = f"{source}: settings.geofence.polygons[0].points"
    pts = inc[0].get("points")
    if not isinstance(pts, list) or len(pts) < 3:
        raise ShowError("geofence polygon needs at least 3 points", where=w)
    xy = [_vec(p[:2] if isinstance(p, list) else p, f"{w}[{i}]", 2) for i, p in enumerate(pts)]
    if len(xy) > 3 and xy[0] == xy[-1]:
        xy = xy[:-1]
    return [(x, -y) for x, y in xy]


def _origin(obj: dict[str, Any]) -> dict[str, float] | None:
    env = obj.get("environment")
    loc = env.get("location") if isinstance(env, dict) else None
    if not isinstance(loc, dict):
        return None
    org = loc.get("origin")
    if not isinstance(org, list) or len(org) < 2:
        return None
    try:
        lon, lat = float(org[0]), float(org[1])
        alt = float(org[2]) if len(org) > 2 and org[2] is not None else 0.0
        heading = float(loc.get("orientation", 0.0) or 0.0)
    except (TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in (lon, lat, alt, heading)):
        return None
    return {"lat": lat, "lon": lon, "alt_amsl": alt, "heading_deg": heading}
