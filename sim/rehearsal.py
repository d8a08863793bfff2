"""Fast rehearsal: the whole fleet in simulated time, faster than real time.

The same controller objects the agent runs (``shared.control``) close the loop
around a vectorised plant (``sim.plant``) with a zero-order hold at the control
rate and a finer RK4 inner step. Metrics stream (``sim.metrics``); positions
are recorded decimated for plots.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared.control.factory import make_controller
from shared.control.gains import CommandLimits, Gains
from shared.show.evaluate import CompiledShow, compile_show
from shared.show.model import Show
from shared.topology import build_graph
from sim.metrics import ErrorStats, min_separation
from sim.plant import make_plant
from sim.wind import parse_wind

__all__ = ["AIRBORNE_Z", "RehearsalConfig", "RehearsalResult", "rehearse"]

AIRBORNE_Z = 0.5
"""Drones below this altitude (m) count as on the ground for separation."""


@dataclass(frozen=True)
class RehearsalConfig:
    controller: str = "smdo-dsc"
    plant: str = "multirotor"
    wind: str = "none"
    rate: float = 50.0  # Hz, control rate
    substeps: int = 2  # plant RK4 steps per control period
    seed: int = 0
    settle_s: float = 2.0  # s, errors before this are not scored
    separation_hz: float = 5.0
    record_hz: float = 10.0
    max_record_values: int = 30_000_000


@dataclass
class RehearsalResult:
    report: dict[str, Any]
    times: np.ndarray = field(repr=False)
    positions: np.ndarray = field(repr=False)  # (T, N, 3) float32, flown
    planned: np.ndarray = field(repr=False)  # (T, N, 3) float32
    colors: np.ndarray = field(repr=False)  # (T, N, 3) uint8
    tracking_rms_t: np.ndarray = field(repr=False)  # (T,) fleet RMS tracking error over time
    estimates: np.ndarray = field(repr=False)  # (T, C) observer estimate of drone 0


def rehearse(show: Show, cfg: RehearsalConfig = RehearsalConfig()) -> RehearsalResult:
    """Fly ``show`` in simulation and score it."""
    wall0 = time.perf_counter()
    cs: CompiledShow = compile_show(show)
    n = cs.n
    gains = Gains().with_overrides(show.controller)
    limits = CommandLimits.from_show(show.limits)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    plant = make_plant(cfg.plant, cs.homes)
    ctrl = make_controller(cfg.controller, n, gains, limits)
    wind = parse_wind(cfg.wind, n, cfg.seed)
    dt = 1.0 / cfg.rate
    steps = math.ceil(show.duration * cfg.rate)
    sep_every = max(1, round(cfg.rate / cfg.separation_hz))
    rec_every = max(1, round(cfg.rate / cfg.record_hz))
    n_rec = steps // rec_every + 1
    if n_rec * n * 3 > cfg.max_record_values:
        rec_every = max(rec_every, math.ceil(steps * n * 3 / cfg.max_record_values))
        n_rec = steps // rec_every + 1
    rec_t = np.zeros(n_rec)
    rec_p = np.zeros((n_rec, n, 3), dtype=np.float32)
    rec_r = np.zeros((n_rec, n, 3), dtype=np.float32)
    rec_rms = np.zeros(n_rec)
    rec_est: list[np.ndarray] = []
    track, form = ErrorStats(), ErrorStats()
    min_sep = (math.inf, -1, -1, 0.0)
    planned_sep = (math.inf, -1, -1, 0.0)
    edges = graph.edges
    max_speed_xy = max_up = max_down = 0.0
    alt_max, alt_min_air = -math.inf, math.inf
    cmd_tv = 0.0
    prev_cmd: np.ndarray | None = None
    r = 0
    for k in range(steps + 1):
        t = k * dt
        ref = cs.reference(min(t, show.duration))
        st = plant.state()
        if t >= cfg.settle_s:
            err = st.pos - ref.pos
            track.add(np.sqrt(np.einsum("ij,ij->i", err, err)))
            if edges.size:
                de = err[edges[:, 0]] - err[edges[:, 1]]
                form.add(np.sqrt(np.einsum("ij,ij->i", de, de)))
        if k % sep_every == 0:
            air = st.pos[:, 2] > AIRBORNE_Z
            d, i, j = min_separation(st.pos, air)
            if d < min_sep[0]:
                min_sep = (d, i, j, t)
            d, i, j = min_separation(ref.pos, ref.pos[:, 2] > AIRBORNE_Z)
            if d < planned_sep[0]:
                planned_sep = (d, i, j, t)
        vxy = np.hypot(st.vel[:, 0], st.vel[:, 1])
        max_speed_xy = max(max_speed_xy, float(vxy.max()))
        max_up = max(max_up, float(st.vel[:, 2].max()))
        max_down = max(max_down, float(-st.vel[:, 2].min()))
        alt_max = max(alt_max, float(st.pos[:, 2].max()))
        if k % rec_every == 0 and r < n_rec:
            rec_t[r] = t
            rec_p[r] = st.pos
            rec_r[r] = ref.pos
            e = st.pos - ref.pos
            rec_rms[r] = math.sqrt(float(np.einsum("ij,ij->", e, e)) / n)
            rec_est.append(np.asarray(ctrl.estimates[0]).copy())
            r += 1
        if k == steps:
            break
        cmd = ctrl.step(st, ref, graph.inputs(st, ref), dt)
        vc = cmd.velocity()
        if prev_cmd is not None:
            cmd_tv += float(np.linalg.norm(vc - prev_cmd, axis=1).sum())
        prev_cmd = vc
        plant.step(dt, cmd, wind.velocity(t, st.pos), cfg.substeps)
    wall = time.perf_counter() - wall0
    colors = cs.colors(rec_t[:r])
    report: dict[str, Any] = {
        "show": show.name,
        "drones": n,
        "duration_s": float(show.duration),
        "controller": cfg.controller,
        "plant": cfg.plant,
        "wind": wind.spec,
        "seed": cfg.seed,
        "rate_hz": cfg.rate,
        "tracking_error_m": track.summary(),
        "formation_error_m": form.summary(),
        "min_separation_m": _round(min_sep[0]),
        "min_separation_pair": [min_sep[1] + 1, min_sep[2] + 1],
        "min_separation_t_s": round(min_sep[3], 2),
        "planned_min_separation_m": _round(planned_sep[0]),
        "window_s": [cfg.settle_s, float(show.duration)],
        "max_speed_xy_mps": round(max_speed_xy, 3),
        "max_climb_mps": round(max_up, 3),
        "max_descent_mps": round(max_down, 3),
        "max_altitude_m": round(alt_max, 3),
        "command_tv_mps": round(cmd_tv / n, 3),
        "wall_s": round(wall, 3),
        "realtime_factor": round(show.duration / wall, 2) if wall > 0 else None,
    }
    _ = alt_min_air
    return RehearsalResult(
        report=report,
        times=rec_t[:r],
        positions=rec_p[:r],
        planned=rec_r[:r],
        colors=colors,
        tracking_rms_t=rec_rms[:r],
        estimates=np.array(rec_est),
    )


def _round(x: float) -> float | None:
    return None if math.isinf(x) else round(x, 4)
