"""Identify the real ArduCopter's GUIDED velocity response and check the autopilot model against it.

    .venv/bin/python bench/identify_autopilot.py          # stock + raised, at once
    .venv/bin/python bench/identify_autopilot.py --limits stock --seconds 60
    .venv/bin/python bench/identify_autopilot.py --replay out/identify/stock.json

Flying (needs ../shared/ardupilot/arducopter, or SKYFORM_ARDUCOPTER): starts the SITL on
``--instance`` (and the next instance for the second limit set, both flown at once), asks for
LOCAL_POSITION_NED at 50 Hz, waits for the EKF position, sets the limits (``stock``: the build's
own; ``raised``: WPNAV_ACCEL 500 cm/s², WPNAV_ACCEL_Z 250 cm/s², PSC_JERK_XY / PSC_JERK_Z 10 m/s³,
WPNAV_SPEED_UP 400 / WPNAV_SPEED_DN 300 cm/s), reads the parameters back, switches to GUIDED, arms,
takes off to 10 m and streams SET_POSITION_TARGET_LOCAL_NED at 50 Hz through a sequence of velocity
profiles (steps, ramps and sines, horizontal and vertical, with and without the acceleration
feed-forward), each preceded by a 3 s hover. ``--seconds`` caps the flown profile time (the
sequence is cut after the last profile that fits). The command and the measured
LOCAL_POSITION_NED (on the autopilot's time_boot_ms clock; commands are put on that clock through
the smallest arrival − time_boot offset, i.e. the least-delayed message) go to
``out/identify/<limits>.json``.

Analysis (also of a recording, ``--replay``): each profile's command replayed through
:class:`sim.physics.autopilot_model.AutopilotModel` with the parameters read from the autopilot,
the model started from the measured velocity at the profile's start. Printed per profile: the RMS of
(model − measured velocity) as a percentage of the RMS of the measured velocity (3-D, over the
whole profile), the delay of the measured and of the modelled velocity behind the command (the
shift maximising their cross-correlation on the excited axis), for steps the time from the
command to 63 % and 90 % of the step, for sines the gain and the phase lag.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # tests.realfc is not an installed package
    sys.path.insert(0, str(REPO))

from sim.physics.autopilot_model import ARDUCOPTER_PARAM_NAMES, AutopilotModel, AutopilotParams  # noqa: E402
from tests.support import arducopter as sitl  # noqa: E402

RATE_HZ = 50.0
HOVER_S = 3.0
TAKEOFF_M = 10.0
RAISED = {
    "WPNAV_ACCEL": 500.0,
    "WPNAV_ACCEL_Z": 250.0,
    "PSC_JERK_XY": 10.0,
    "PSC_JERK_Z": 10.0,
    "WPNAV_SPEED_UP": 400.0,
    "WPNAV_SPEED_DN": 300.0,
}
OUT = REPO / "out" / "identify"

Profile = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Spec:
    """One velocity profile: ``fn(t) -> (vel, acc)`` (K, 3) each, local frame, t from its start."""

    name: str
    kind: str  # step | ramp | sine
    axis: int
    duration: float
    fn: Profile
    ff: bool = False
    freq: float = 0.0
    amp: float = 0.0


def _axis(t: np.ndarray, axis: int, v: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vel = np.zeros((t.size, 3))
    acc = np.zeros((t.size, 3))
    vel[:, axis] = v
    acc[:, axis] = a
    return vel, acc


def step(axis: int, amp: float, on: float, off: float) -> Profile:
    def fn(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _axis(t, axis, np.where(t < on, amp, 0.0), np.zeros_like(t))

    return fn


def ramp(axis: int, slope: float, t_ramp: float, hold: float) -> Profile:
    """0 → slope·t_ramp over t_ramp, held, back to 0 over t_ramp, then 0."""

    def fn(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        top = slope * t_ramp
        t2 = t_ramp + hold
        v = np.select(
            [t < t_ramp, t < t2, t < t2 + t_ramp], [slope * t, top, top - slope * (t - t2)], 0.0
        )
        a = np.select([t < t_ramp, t < t2, t < t2 + t_ramp], [slope, 0.0, -slope], 0.0)
        return _axis(t, axis, v, a)

    return fn


def sine(axis: int, amp: float, freq: float, periods: float) -> Profile:
    w = 2 * math.pi * freq
    end = periods / freq

    def fn(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        on = t < end
        return _axis(
            t,
            axis,
            np.where(on, amp * np.sin(w * t), 0.0),
            np.where(on, amp * w * np.cos(w * t), 0.0),
        )

    return fn


def profiles() -> list[Spec]:
    """The flown sequence (x north, y east, z up); net displacement small, altitude kept > 5 m."""
    s: list[Spec] = [
        Spec("step x 0.5", "step", 0, 10.0, step(0, 0.5, 5.0, 5.0), amp=0.5),
        Spec("step x 3", "step", 0, 13.0, step(0, 3.0, 7.0, 6.0), amp=3.0),
        Spec("step z +0.5", "step", 2, 8.0, step(2, 0.5, 4.0, 4.0), amp=0.5),
        Spec("step z +2", "step", 2, 10.0, step(2, 2.0, 5.0, 5.0), amp=2.0),
        Spec("step z -1.5", "step", 2, 10.0, step(2, -1.5, 5.0, 5.0), amp=-1.5),
        Spec("ramp x 0.5/s", "ramp", 0, 17.0, ramp(0, -0.5, 6.0, 2.0)),
        Spec("ramp x 0.5/s ff", "ramp", 0, 17.0, ramp(0, 0.5, 6.0, 2.0), ff=True),
    ]
    for f, amp, periods in ((0.1, 1.0, 1.0), (0.3, 1.0, 2.0), (1.0, 0.5, 5.0)):
        dur = periods / f + 2.0
        for ff in (False, True):
            name = f"sine y {f:g} Hz" + (" ff" if ff else "")
            s.append(Spec(name, "sine", 1, dur, sine(1, amp, f, periods), ff, f, amp))
    for ff in (False, True):
        name = "sine z 0.3 Hz" + (" ff" if ff else "")
        s.append(Spec(name, "sine", 2, 8.7, sine(2, 0.5, 0.3, 2.0), ff, 0.3, 0.5))
    return s


def build_sequence(
    seconds: float | None = None, names: list[str] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """Command arrays (K, 3) vel, acc, ff mask (K,) and the segments: the profiles named (all
    by default) that fit in ``seconds``."""
    vel, acc, ffm, segs = [], [], [], []
    k = 0
    used = 0.0
    chosen = [s for s in profiles() if names is None or s.name in names]
    for spec in chosen:
        total = HOVER_S + spec.duration
        if seconds is not None and used + total > seconds + 1e-9:
            break
        used += total
        n_h = round(HOVER_S * RATE_HZ)
        n_p = round(spec.duration * RATE_HZ)
        t = np.arange(n_p) / RATE_HZ
        v, a = spec.fn(t)
        vel += [np.zeros((n_h, 3)), v]
        acc += [np.zeros((n_h, 3)), a if spec.ff else np.zeros_like(a)]
        ffm += [np.zeros(n_h, bool), np.full(n_p, spec.ff)]
        segs.append({"name": spec.name, "k0": k, "k_start": k + n_h, "k1": k + n_h + n_p})
        k += n_h + n_p
    n_end = round(2 * RATE_HZ)  # a hover at the end: the last profile's tail
    vel += [np.zeros((n_end, 3))]
    acc += [np.zeros((n_end, 3))]
    ffm += [np.zeros(n_end, bool)]
    return np.vstack(vel), np.vstack(acc), np.concatenate(ffm), segs


def fly_on(
    master: Any,
    params: dict[str, float],
    names: list[str] | None = None,
    limits: str = "stock",
    seconds: float | None = None,
) -> dict[str, Any]:
    """Fly the profiles on a vehicle already airborne in GUIDED; the recording (a JSON-able
    dict: the commands on the autopilot's clock, the measured LOCAL_POSITION_NED)."""
    vel, acc, ffm, segs = build_sequence(seconds, names)
    rec = _fly_mixed(master, vel, acc, ffm)
    offset = float(np.min(rec["lpn_wall"] - rec["lpn_boot"]))
    return {
        "limits": limits,
        "rate_hz": RATE_HZ,
        "params": params,
        "segments": segs,
        "cmd_boot": (rec["cmd_wall"] - offset).tolist(),
        "cmd_vel": vel.tolist(),
        "cmd_acc": acc.tolist(),
        "cmd_ff": ffm.tolist(),
        "lpn_boot": rec["lpn_boot"].tolist(),
        "lpn_pos": rec["lpn_pos"].tolist(),
        "lpn_vel": rec["lpn_vel"].tolist(),
        "arrival_minus_boot_spread_s": float(np.ptp(rec["lpn_wall"] - rec["lpn_boot"])),
    }


def fly(limits: str, instance: int, seconds: float | None, out: Path) -> Path:
    """Fly the whole sequence on a fresh SITL at ``instance``; the recording's path."""
    run_dir = Path(tempfile.mkdtemp(prefix=f"skyform-identify-{limits}-"))
    sim = sitl.start_sitl(run_dir, instance=instance)
    try:
        master = sitl.connect(sim)
        sitl.wait_local_position(master, timeout=120.0)
        if limits == "raised":
            for name, value in RAISED.items():
                sitl.set_param(master, name, value)
        params = sitl.read_params(master, ARDUCOPTER_PARAM_NAMES)
        print(f"[{limits}] EKF position; taking off", flush=True)
        sitl.guided_takeoff(master, TAKEOFF_M, timeout=90.0)
        print(f"[{limits}] flying the profiles", flush=True)
        doc = fly_on(master, params, None, limits, seconds)
        master.close()
    finally:
        sim.stop()
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{limits}.json"
    path.write_text(json.dumps(doc))
    return path


def _fly_mixed(master: Any, vel: np.ndarray, acc: np.ndarray, ffm: np.ndarray) -> dict[str, Any]:
    """fly_setpoints in runs of equal ff flag (velocity-only type_mask where the flag is off)."""
    parts: list[dict[str, Any]] = []
    edges = np.flatnonzero(np.diff(ffm.astype(int))) + 1
    for lo, hi in zip(np.r_[0, edges], np.r_[edges, ffm.size], strict=True):
        a = acc[lo:hi] if ffm[lo] else None
        parts.append(sitl.fly_setpoints(master, vel[lo:hi], a, RATE_HZ))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


# ---------------------------------------------------------------- analysis


def _delay(t: np.ndarray, u: np.ndarray, y: np.ndarray, max_s: float = 4.0) -> float:
    """Shift (s) of y behind u maximising their cross-correlation (uniform t)."""
    dt = t[1] - t[0]
    u0, y0 = u - u.mean(), y - y.mean()
    best, best_k = -np.inf, 0
    for k in range(round(max_s / dt) + 1):
        c = float(np.dot(u0[: u0.size - k], y0[k:]))
        if c > best:
            best, best_k = c, k
    return best_k * dt


def _rise(t: np.ndarray, y: np.ndarray, amp: float, frac: float) -> float:
    idx = np.flatnonzero(y / amp >= frac)
    return float(t[idx[0]]) if idx.size else math.nan


def _sine_fit(t: np.ndarray, y: np.ndarray, freq: float) -> tuple[float, float]:
    """Amplitude and phase (deg, + = lagging) of y's component at ``freq``."""
    w = 2 * math.pi * freq
    basis = np.column_stack((np.sin(w * t), np.cos(w * t), np.ones_like(t)))
    c, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(math.hypot(c[0], c[1])), float(-math.degrees(math.atan2(c[1], c[0])))


def analyse(
    doc: dict[str, Any], flavour: str = "arducopter", params: AutopilotParams | None = None
) -> list[dict[str, Any]]:
    """Replay each profile through the model; per-profile figures (see the module docstring).
    ``params``: the model's parameters (default: from the recording's autopilot parameters)."""
    if params is None:
        params = AutopilotParams.from_params(doc["params"], flavour)
    cb = np.asarray(doc["cmd_boot"])
    cv, ca, cf = np.asarray(doc["cmd_vel"]), np.asarray(doc["cmd_acc"]), np.asarray(doc["cmd_ff"])
    lb, lv = np.asarray(doc["lpn_boot"]), np.asarray(doc["lpn_vel"])
    lp = np.asarray(doc["lpn_pos"])
    dt = 1.0 / doc["rate_hz"]
    specs = {s.name: s for s in profiles()}
    rows = []
    for seg in doc["segments"]:
        spec = specs[seg["name"]]
        k0, ks, k1 = seg["k0"], seg["k_start"], seg["k1"]
        t0, t1 = cb[k0], cb[k1 - 1] + dt
        # The model runs on a uniform grid from the segment start, the commands held (ZOH).
        grid = t0 + np.arange(round((t1 - t0) / dt)) * dt
        idx = np.clip(np.searchsorted(cb, grid, side="right") - 1, k0, k1 - 1)
        # The EKF's velocity reads a few cm/s off at hover (the position holds still): that
        # offset, the mean over the last 2 s of the hover before the profile, is taken out.
        hover = (lb >= cb[ks] - 2.0) & (lb < cb[ks])
        bias = lv[hover].mean(axis=0) if hover.any() else np.zeros(3)
        m0 = np.argmin(np.abs(lb - t0))
        model = AutopilotModel(params, pos0=lp[m0][None, :], vel0=(lv[m0] - bias)[None, :])
        mv = np.empty((grid.size, 3))
        for i, k in enumerate(idx):
            model.step(dt, cv[k][None, :], ca[k][None, :] if cf[k] else None)
            mv[i] = model.vel[0]
        sel = (lb >= t0 + dt) & (lb <= t1)
        tm, meas = lb[sel], lv[sel] - bias
        mod = np.column_stack([np.interp(tm, grid + dt, mv[:, j]) for j in range(3)])
        cmd = cv[np.clip(np.searchsorted(cb, tm, side="right") - 1, k0, k1 - 1)]
        err = 100 * math.sqrt(np.mean(np.sum((mod - meas) ** 2, 1)) / np.mean(np.sum(meas**2, 1)))
        # The same against the velocity the EKF's own position implies (central difference over
        # ±2 samples, 80 ms: time_boot_ms's 1 ms steps would make a 20 ms difference jitter 5 %).
        ii = np.flatnonzero(sel)
        ii = ii[(ii >= 2) & (ii < lb.size - 2)]
        dpos = (lp[ii + 2] - lp[ii - 2]) / (lb[ii + 2] - lb[ii - 2])[:, None]
        mod_p = np.column_stack([np.interp(lb[ii], grid + dt, mv[:, j]) for j in range(3)])
        err_pos = 100 * math.sqrt(
            np.mean(np.sum((mod_p - dpos) ** 2, 1)) / np.mean(np.sum(dpos**2, 1))
        )
        ax = spec.axis
        tu = grid - cb[ks]
        cu = cv[idx, ax]
        mu = np.interp(grid, tm, meas[:, ax])
        row: dict[str, Any] = {
            "profile": seg["name"],
            "rms_pct": err,
            "rms_pos_pct": err_pos,
            "delay_meas_s": _delay(tu, cu, mu),
            "delay_model_s": _delay(tu, cu, mv[:, ax]),
            "cmd_rms": float(np.sqrt(np.mean(cmd[:, ax] ** 2))),
            "ekf_offset_mps": float(np.linalg.norm(bias)),
        }
        if spec.kind == "step":
            on = tu >= 0
            for frac in (0.63, 0.9):
                row[f"t{round(frac * 100)}_meas_s"] = _rise(tu[on], mu[on], spec.amp, frac)
                row[f"t{round(frac * 100)}_model_s"] = _rise(tu[on], mv[on, ax], spec.amp, frac)
            row["peak_meas"] = float(np.max(mu[on] / spec.amp)) * spec.amp
            row["peak_model"] = float(np.max(mv[on, ax] / spec.amp)) * spec.amp
        if spec.kind == "ramp":
            # Lag behind the ramp (s): velocity shortfall over the slope, in the ramp's 2nd half.
            slope = float(cv[ks + 1, ax] - cv[ks, ax]) * doc["rate_hz"]
            late = (tu >= 3.0) & (tu < 6.0)
            row["ramp_lag_meas_s"] = float(np.mean(cu[late] - mu[late]) / slope)
            row["ramp_lag_model_s"] = float(np.mean(cu[late] - mv[late, ax]) / slope)
        if spec.kind == "sine":
            win = (tu >= 1.0 / spec.freq * 0.5) & (tu < spec.duration - 2.0)
            a_m, p_m = _sine_fit(tu[win], mu[win], spec.freq)
            a_o, p_o = _sine_fit(tu[win], mv[win, ax], spec.freq)
            row |= {
                "gain_meas": a_m / spec.amp,
                "phase_meas_deg": p_m,
                "gain_model": a_o / spec.amp,
                "phase_model_deg": p_o,
            }
        rows.append(row)
    return rows


def _fmt(v: Any, spec: str = ".2f") -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def report(doc: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    p = doc["params"]
    head = (
        f"limits {doc['limits']}: WPNAV_ACCEL {p.get('WPNAV_ACCEL')} WPNAV_ACCEL_Z "
        f"{p.get('WPNAV_ACCEL_Z')} PSC_JERK_XY {p.get('PSC_JERK_XY')} "
        f"PSC_JERK_Z {p.get('PSC_JERK_Z')}"
    )
    lines = [
        head,
        "| profile | RMS err % | delay meas / model s | t63 meas / model s | t90 meas / model s "
        "| gain meas / model | phase meas / model deg | ramp lag meas / model s "
        "| RMS err vs position-derived % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['profile']} | {r['rms_pct']:.1f} | {_fmt(r['delay_meas_s'])} / "
            f"{_fmt(r['delay_model_s'])} | {_fmt(r.get('t63_meas_s'))} / "
            f"{_fmt(r.get('t63_model_s'))} "
            f"| {_fmt(r.get('t90_meas_s'))} / {_fmt(r.get('t90_model_s'))} "
            f"| {_fmt(r.get('gain_meas'))} / {_fmt(r.get('gain_model'))} "
            f"| {_fmt(r.get('phase_meas_deg'), '.0f')} / {_fmt(r.get('phase_model_deg'), '.0f')} "
            f"| {_fmt(r.get('ramp_lag_meas_s'))} / {_fmt(r.get('ramp_lag_model_s'))} "
            f"| {r['rms_pos_pct']:.1f} |"
        )
    worst = max(r["rms_pct"] for r in rows)
    lines.append(f"worst RMS error {worst:.1f} % of the measured RMS velocity")
    return "\n".join(lines)


def _fly_child(limits: str, instance: int, seconds: float | None, out: str) -> None:
    fly(limits, instance, seconds, Path(out))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--limits", choices=("stock", "raised", "both"), default="both")
    ap.add_argument(
        "--instance", type=int, default=6, help="SITL instance (both: this and the next)"
    )
    ap.add_argument("--seconds", type=float, default=None, help="cap on the flown profile time (s)")
    ap.add_argument("--out", type=Path, default=OUT, help="recordings folder")
    ap.add_argument("--replay", type=Path, nargs="*", help="analyse these recordings, fly nothing")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    if args.replay:
        paths = list(args.replay)
    else:
        reason = sitl.skip_reason()
        if reason is not None:
            print(f"identify_autopilot: error: {reason}", file=sys.stderr)
            return 2
        kinds = ["stock", "raised"] if args.limits == "both" else [args.limits]
        procs = []
        for i, kind in enumerate(kinds):
            pr = mp.Process(
                target=_fly_child, args=(kind, args.instance + i, args.seconds, str(args.out))
            )
            pr.start()
            procs.append(pr)
        for pr in procs:
            pr.join()
        if any(pr.exitcode for pr in procs):
            print("identify_autopilot: error: a flight failed (see above)", file=sys.stderr)
            return 1
        paths = [args.out / f"{k}.json" for k in kinds]
    figures = {}
    for path in paths:
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            print(f"identify_autopilot: error: cannot read {path} ({e})", file=sys.stderr)
            return 2
        rows = analyse(doc)
        figures[doc["limits"]] = rows
        print(report(doc, rows))
        print()
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    t_start = time.monotonic()
    rc = main()
    print(f"({time.monotonic() - t_start:.0f} s)", file=sys.stderr)
    sys.exit(rc)
