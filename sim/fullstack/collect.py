"""The report of a full-stack run: the fast rehearsal's keys plus the wire-only figures."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.fullstack.record import FlightRecord, Scored
from sim.fullstack.scoring import Track, airborne_errors, path_errors, score_track, scored_mask
from sim.fullstack.summary import FullStackReport

if TYPE_CHECKING:
    from sim.rehearsal import RehearsalResult

__all__ = ["collect", "realtime_factor", "scored_until"]


def _pct(xs: list[float]) -> dict[str, float] | None:
    if not xs:
        return None
    a = np.asarray(xs)
    return {
        "p50": round(float(np.percentile(a, 50)), 2),
        "p95": round(float(np.percentile(a, 95)), 2),
        "max": round(float(a.max()), 2),
    }


def _latency(agents: list[dict[str, Any]], kind: str, t0: float) -> dict[str, float] | None:
    """From the POST at ``t0`` to each agent's first command of ``kind``: a GCS restarted
    mid-show delivers the LoadShow again, and that one answers no POST of this run."""
    if t0 <= 0:
        return None
    xs = []
    for a in agents:
        first = next((utc for k, _, utc in a["commands"] if k == kind), None)
        if first is not None:
            xs.append((first - t0) * 1e3)
    return _pct(xs)


def neighbour_packets(agents: list[dict[str, Any]], injected: float) -> dict[str, Any]:
    """Neighbour datagrams sent and accepted among live agents: what the others sent to
    an agent after it was killed (no one left to receive it) is not a loss."""
    sent = sum(a["nbr_sent"] for a in agents)
    to_dead = sum(a.get("nbr_sent_to_killed", 0) for a in agents)
    live = sent - to_dead
    acc = sum(a["nbr_accepted"] for a in agents)
    seen = sum(a["loss_seen"] for a in agents)
    dropped = sum(a["loss_dropped"] for a in agents)
    return {
        "sent": sent,
        "sent_to_killed": to_dead,
        "accepted": acc,
        "loss": round(1.0 - acc / live, 4) if live > 0 else None,
        "injected_loss": injected,
        "dropped_by_fault": dropped,
        "dropped_fraction": round(dropped / seen, 4) if seen else 0.0,
        "stale": sum(a["nbr_stale"] for a in agents),
    }


def collect(
    run: FlightRecord,
    track_path: Path,
    sitl_stats: dict[str, Any],
    worker_stats: list[dict[str, Any]],
    *,
    cpu: dict[str, Any],
    wall: dict[str, float],
) -> Scored:
    show, cs, cfg, n = run.show, run.cs, run.cfg, run.n
    agents = sorted((a for w in worker_stats for a in w["agents"]), key=lambda a: a["sysid"])
    errors = [e for w in worker_stats for e in w["errors"]]
    start = run.start_utc
    d = np.load(track_path)
    t_show = d["utc"] - (start if start is not None else d["utc"][-1] + 1e9)
    # The SITL records in its north-aligned frame; the show is scored in its own.
    pos, vel = cs.axes.from_north(d["pos"]), cs.axes.from_north(d["vel"])
    tr = Track(t_show, pos, vel, d["armed"])
    dead = {f["sysid"] - 1: float(f["at_s"]) for f in run.faults if f["kind"] == "kill-agent"}
    end_s = scored_until(run)
    scored = score_track(show, cs, tr, settle_s=cfg.settle_s, end_s=end_s, dead_from=dead)
    final = pos[-1]
    homes = np.asarray(cs.homes)
    landed = [s for s in range(1, n + 1) if not d["armed"][-1, s - 1] and final[s - 1, 2] < 0.3]
    report: dict[str, Any] = {
        "mode": "wire",
        "show": show.name,
        "drones": n,
        "duration_s": float(show.duration),
        "controller": "smdo-dsc",
        "plant": "multirotor",
        "wind": cfg.wind,
        "sensor": cfg.sensor,
        "downwash": False,
        "tau_spread": 0.0,
        "seed": cfg.seed,
        "rate_hz": cfg.rate,
        "api": cfg.api,
        **scored,
        "observer_error_mps2": None,  # the agents' estimates stay on board
        "observer_error_mps": None,
        "latency_s": None,  # not injected: the stack's own, which the agents measure
        "command_tv_mps": None,
        "wall_s": round(wall["total_s"], 3),
        # older tracks have no host clock; their utc follows it within 2 ms (SimFleet)
        "realtime_factor": realtime_factor(
            t_show, d["t"], d["wall"] if "wall" in d.files else d["utc"], end_s
        ),
    }
    report["flown"] = start is not None
    report["start_refused"] = run.refused
    report["interrupted"] = run.interrupted
    # the show time of the Ctrl-C, where window_s ends (None: not interrupted in the show)
    report["interrupted_at_s"] = round(end_s, 2) if run.interrupted and start is not None else None
    report["landed"] = {
        "all": len(landed) == n,
        "count": len(landed),
        "not_landed": sorted(set(range(1, n + 1)) - set(landed)),
        "max_dist_from_home_m": round(
            float(np.linalg.norm(final[:, :2] - homes[:, :2], axis=1).max()), 3
        ),
    }
    ticks = sum(a["ticks"] for a in agents)
    missed = sum(a["missed"] for a in agents)
    loops = [a["loop"] for a in agents if a["loop"]]
    report["loop_deadline_misses"] = {
        "ticks": ticks,
        "missed": missed,
        "fraction": round(missed / ticks, 5) if ticks else None,
        "skips": sum(a["skipped"] for a in agents),
        "worst_late_ms": round(max((a["worst_late_ms"] for a in agents), default=0.0), 2),
        "jitter_p99_ms_max": round(max((lp["jitter_p99_ms"] for lp in loops), default=0.0), 3),
        "cpu_per_tick_ms_p50": round(float(np.median([lp["cpu_p50_ms"] for lp in loops])), 3)
        if loops
        else None,
        # Every miss per second of show time (negative: take-off before t = 0): where in
        # the flight the deadlines were lost.
        "by_show_second": _by_second(agents, start),
    }
    report["neighbour_packets"] = neighbour_packets(agents, cfg.loss)
    report["command_latency_ms"] = {
        "load": _latency(agents, "LoadShow", run.t_load_post),
        "start": _latency(agents, "StartAt", run.t_start_post),
        "rest_round_trip": {k: round(v, 1) for k, v in run.rest_ms.items()},
    }
    report["agents"] = {
        "phases": {str(a["sysid"]): a["phase"] for a in agents},
        "autopilot_links": sorted({a.get("autopilot_link", "?") for a in agents}),
        "failsafes": {str(a["sysid"]): a["failsafes"] for a in agents if a["failsafes"]},
        "mqtt_connects": {str(a["sysid"]): a["mqtt_connects"] for a in agents},
        "errors": errors,
        "gc_pauses": [w.get("gc") for w in worker_stats],
        "worker_cpu_user_sys_s": [
            [round(w.get("cpu_user_s", 0.0), 2), round(w.get("cpu_sys_s", 0.0), 2)]
            for w in worker_stats
        ],
        "first_misses_t_s": {
            str(a["sysid"]): [round(u - start, 2) for u, _ in a["miss_at"][:10]]
            for a in agents
            if a["miss_at"] and start is not None
        },
    }
    report["faults"] = []  # below: the loss's baseline is the fast comparison's
    report["sitl"] = {
        "ticks": sitl_stats["ticks"],
        "late_ticks": sitl_stats["late_ticks"],
        "dropped_steps": sitl_stats["dropped_steps"],
    }
    flight_s = max(wall["flight_s"], 1e-9)
    sitl_cpu = float(sitl_stats["cpu_s"]) - float(cpu["sitl0_s"])
    agents_cpu = sum(
        float(w["cpu_s"]) - c0 for w, c0 in zip(worker_stats, cpu["workers0_s"], strict=True)
    )
    split = {"sitl": sitl_cpu, "agents": agents_cpu}
    if cpu["broker_s"] is not None:
        split["gcs"] = cpu["main_s"]
        split["broker"] = float(cpu["broker_s"])
    else:
        split["gcs+broker"] = cpu["main_s"]
    report["cpu"] = {
        "wall_s": round(flight_s, 2),
        "workers": len(worker_stats),
        "cpu_s": {k: round(v, 2) for k, v in split.items()},
        "cores_busy": round(sum(split.values()) / flight_s, 3),
        "per_drone_ms_per_s": {k: round(v / flight_s / n * 1e3, 3) for k, v in split.items()},
    }
    recordings = {"wire": _flown(run, tr)}
    flown = start is not None and bool(np.any((tr.t >= 0) & (tr.t <= run.cs.duration)))
    report["fast_comparison"] = None
    if cfg.compare_fast and flown:  # a start refused flew nothing to compare
        fast, report["fast_comparison"] = _compare_fast(run, tr, dead, report, end_s)
        recordings["fast"] = fast
    report["faults"] = _fault_effects(run, tr, report, end_s)
    report["events"] = [
        {"t_s": round(e["utc"] - start, 2) if start else None, "msg": e["msg"]} for e in run.events
    ]
    return Scored(FullStackReport(**report), recordings)


def scored_until(run: FlightRecord) -> float:
    """Show time [s] the tracking and formation errors are scored to: the show's end, or
    the Ctrl-C's time when the run was interrupted in the show (after it the fleet was
    sent to land: that descent is not the show, and it read as metres of error)."""
    dur = float(run.show.duration)
    if run.interrupted and run.start_utc is not None and run.interrupted_utc is not None:
        return max(0.0, min(dur, run.interrupted_utc - run.start_utc))
    return dur


def realtime_factor(
    t_show: np.ndarray, sim_t: np.ndarray, wall: np.ndarray, end_s: float
) -> float | None:
    """Simulated seconds per host second over the show flown (show time ``t_show`` [s]
    in 0..``end_s``), from the SITL's recorded samples: its simulated time ``sim_t`` [s]
    and host clock ``wall`` [s]. 1.0 in real time; below it where the SITL fell behind
    (it drops steps rather than spiral). None without two samples over a span."""
    flight = (t_show >= 0.0) & (t_show <= end_s)
    if flight.sum() < 2:
        return None
    span_wall = float(wall[flight][-1] - wall[flight][0])
    if span_wall <= 0.0:
        return None
    return round(float(sim_t[flight][-1] - sim_t[flight][0]) / span_wall, 3)


def _fault_effects(
    run: FlightRecord, tr: Track, report: dict[str, Any], end_s: float
) -> list[dict[str, Any]]:
    """Each fault with what it measurably did to the errors [m]: the same samples as
    the report's tracking error (``scored_mask``: settle..end_s, plan at or above the
    air floor), each drone left out from the time its agent was killed, unless said."""
    cs, n, out = run.cs, run.n, []
    ref = cs.sample(np.clip(tr.t, 0.0, cs.duration)).pos
    err = np.linalg.norm(tr.pos.astype(np.float64) - ref, axis=-1)
    scored = scored_mask(tr.t, ref, settle_s=run.cfg.settle_s, end_s=end_s)
    kills = {f["sysid"]: float(f["at_s"]) for f in run.faults if f["kind"] == "kill-agent"}
    live = scored.copy()
    for s, at in kills.items():
        live[tr.t >= at, s - 1] = False
    for f in run.faults:
        f = dict(f)
        at = float(f["at_s"])
        if f["kind"] == "kill-agent":
            row = f["sysid"] - 1
            others = np.ones(n, dtype=bool)
            others[row] = False
            before = live & (tr.t < at)[:, None] & others
            after = live & (tr.t >= at + 2.0)[:, None]  # its row is not live from `at`
            f["others_tracking_rms_before_m"] = _rms(err[before])
            f["others_tracking_rms_after_m"] = _rms(err[after])
            # the held vehicle against the plan it no longer flies, while that is airborne
            drift = err[:, row][scored[:, row] & (tr.t >= at + 2.0)]
            f["killed_drift_max_m"] = round(float(drift.max()), 3) if drift.size else None
            f["killed_landed"] = f["sysid"] not in report["landed"]["not_landed"]
            held = (
                "setpoint-timeout failsafe held and landed the vehicle"
                if f["killed_landed"]
                else "vehicle not down at the end"
            )
            f["effect"] = (
                f"{held}; the others' tracking rms {_m(f['others_tracking_rms_before_m'])} "
                f"before, {_m(f['others_tracking_rms_after_m'])} after"
            )
        elif f["kind"] == "restart-gcs":
            conn = report["agents"]["mqtt_connects"]
            # the agents still running at the restart: a killed one cannot reconnect
            running = [s for s in range(1, n + 1) if kills.get(s, np.inf) > at]
            back = sum(1 for s in running if conn.get(str(s), 0) >= 2)
            f["agents_running"] = len(running)
            f["agents_reconnected"] = back
            f["tracking_rms_before_m"] = _rms(err[live & (tr.t < at)[:, None]])
            f["tracking_rms_after_m"] = _rms(err[live & (tr.t >= at)[:, None]])
            f["effect"] = (
                f"{back} of {len(running)} running agents reconnected"
                + ("" if back == len(running) else f", {len(running) - back} did not")
                + f"; fleet tracking rms {_m(f['tracking_rms_before_m'])} before, "
                f"{_m(f['tracking_rms_after_m'])} after"
            )
        out.append(f)
    if run.cfg.loss > 0:
        wire = report["formation_error_m"]["rms"]
        fc = report.get("fast_comparison")
        base = fc["airborne_formation_error_m"]["fast"]["rms"] if fc else None
        out.append(
            {
                "kind": "loss",
                "p": run.cfg.loss,
                "measured": report["neighbour_packets"]["loss"],
                "formation_rms_m": wire,
                "fast_formation_rms_m": base,  # the same show without loss, same window
                "effect": f"formation error rms {wire:.3f} m"
                + (
                    " (no baseline: the fast comparison was not run)"
                    if base is None
                    else f" against {base:.3f} m in the fast rehearsal without loss "
                    f"({(wire - base) * 100:+.1f} cm)"
                ),
            }
        )
    for s, ms in run.cfg.clock_offsets_ms:
        own = np.zeros(n, dtype=bool)
        own[s - 1] = True
        mine, theirs = _rms(err[live & own]), _rms(err[live & ~own])
        out.append(
            {
                "kind": "clock-offset",
                "sysid": s,
                "ms": ms,
                "tracking_rms_m": mine,
                "others_tracking_rms_m": theirs,
                "effect": "start refused by the GCS"
                if run.refused
                else f"flew {ms:.0f} ms off the fleet's clock: tracking rms {_m(mine)} "
                f"against {_m(theirs)} for the others",
            }
        )
    return out


def _m(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f} m"


def _by_second(agents: list[dict[str, Any]], start: float | None) -> dict[str, int]:
    if start is None:
        return {}
    counts: dict[int, int] = {}
    for a in agents:
        # Keys are whole UTC seconds (JSON made them strings); a bin straddles two show
        # seconds, and goes to the one it starts in.
        for utc, c in a["miss_by_s"].items():
            k = math.floor(int(utc) - start)
            counts[k] = counts.get(k, 0) + int(c)
    return {str(k): counts[k] for k in sorted(counts)}


def _rms(x: np.ndarray) -> float | None:
    return round(float(np.sqrt(np.mean(x * x))), 4) if x.size else None


def _flown(run: FlightRecord, tr: Track) -> RehearsalResult:
    """The flown paths (0..duration, show frame) as the fast rehearsal records its own,
    for the same plot. The agents' observer estimates are on board, not in the SITL's
    states: those rows are NaN (unknown), and the plot draws the observer from a run
    that has them."""
    from sim.rehearsal import RehearsalResult

    cs = run.cs
    keep = (tr.t >= 0) & (tr.t <= cs.duration)
    t = tr.t[keep].astype(np.float64)
    pos = tr.pos[keep].astype(np.float32)
    planned = cs.sample(t).pos.astype(np.float32) if t.size else np.zeros_like(pos)
    err = np.linalg.norm(pos.astype(np.float64) - planned, axis=-1)
    rms_t = np.sqrt(np.mean(err * err, axis=1)) if t.size else np.zeros(0)
    colors = cs.colors(t) if t.size else np.zeros((0, run.n, 3), dtype=np.uint8)
    nan = np.full((t.size, 3), np.nan)
    return RehearsalResult(
        report=None,
        times=t,
        positions=pos,
        planned=planned,
        colors=colors,
        tracking_rms_t=rms_t,
        estimates=np.full((t.size, 6), np.nan),
        disturbance=nan,
        air=nan.copy(),
    )


def _compare_fast(
    run: FlightRecord, tr: Track, dead: dict[int, float], report: dict[str, Any], end_s: float
) -> tuple[RehearsalResult, dict[str, Any]]:
    """The fast rehearsal of the same show, wind and seed, and both runs' airborne
    tracking and formation errors [m] over the same samples (``scored_mask`` to
    ``end_s``, show time [s])."""
    from sim.rehearsal import RehearsalConfig, rehearse

    t0 = time.perf_counter()
    fast = rehearse(
        run.show,
        RehearsalConfig(
            wind=run.cfg.wind,
            seed=run.cfg.seed,
            sensor=run.cfg.sensor,
            rate=run.cfg.rate,
            tau_spread=0.0,
            downwash=False,
        ),
    )
    wall = time.perf_counter() - t0
    fr = fast.scored()
    cs = run.cs
    keep = (tr.t >= 0) & (tr.t <= cs.duration)
    t = tr.t[keep]
    planned = cs.sample(t).pos
    alive = np.ones((t.size, run.n), dtype=bool)
    for row, td in dead.items():
        alive[t >= td, row] = False
    settle = run.cfg.settle_s
    wire_air = airborne_errors(t, tr.pos[keep], planned, settle_s=settle, end_s=end_s, alive=alive)
    fast_air, fast_form = path_errors(
        run.show, cs, fast.times, fast.positions, fast.planned, settle_s=settle, end_s=end_s
    )
    delta = wire_air["rms"] - fast_air["rms"]
    return fast, {
        "fast": {
            "tracking_error_m": fr.tracking_error_m,
            "formation_error_m": fr.formation_error_m,
            "min_separation_m": fr.min_separation_m,
            "wall_s": round(wall, 3),
            "realtime_factor": fr.realtime_factor,
        },
        "airborne_tracking_error_m": {"wire": wire_air, "fast": fast_air},
        "airborne_formation_error_m": {"wire": report["formation_error_m"], "fast": fast_form},
        "airborne_rms_delta_m": round(delta, 4),
        "note": "airborne: samples where the plan is at or above the agent's 1.5 m floor; "
        "below it the autopilot takes off and lands. Same wind spec and seed; the fast "
        "run without downwash and actuator spread, as the SITL.",
        "wall_ratio": round(report["cpu"]["wall_s"] / wall, 1) if wall > 0 else None,
    }
