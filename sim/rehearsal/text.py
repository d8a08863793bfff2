"""The rehearsal report as text for the terminal (the data: ``RehearsalReport``, whose
``to_json()`` is the JSON report)."""

from __future__ import annotations

from typing import Any

__all__ = ["format_comparison", "format_report"]


def _stat(d: dict[str, float]) -> str:
    return (
        f"rms {d['rms'] * 100:6.2f} cm  p95 {d['p95'] * 100:6.2f} cm  max {d['max'] * 100:6.2f} cm"
    )


def _m(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f} m"


def _separation(r: dict[str, Any]) -> str:
    if r["min_separation_m"] is None and r["planned_min_separation_m"] is None:
        return "n/a (one drone)" if r["drones"] == 1 else "n/a"
    return (
        f"{_m(r['min_separation_m'])} flown "
        f"(slots {r['min_separation_pair'][0]}-{r['min_separation_pair'][1]} "
        f"at t={r['min_separation_t_s']:.1f} s), {_m(r['planned_min_separation_m'])} planned"
    )


def _cm(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 100:.2f} cm"


def _ms(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1000:.0f} ms"


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 100:.2f} %"


def _autopilot(r: dict[str, Any]) -> list[str]:
    """The line naming the autopilot limits the rehearsal raised, where it raised any."""
    raised = r.get("autopilot_params") or {}
    if not raised:
        return []
    said = ", ".join(f"{k} {v:g}" for k, v in sorted(raised.items()))
    return [f"  autopilot        raised to the show's limits (skyform agent --set-limits): {said}"]


def _spread(s: float | None) -> str:
    if s is None:  # the autopilot model: one identified response, no spread of lags
        return "actuator spread n/a (the autopilot's identified response)"
    return f"actuator spread ±{s * 100:.0f} %"


def format_report(r: dict[str, Any]) -> str:
    if r.get("flown") is False:
        return _not_flown(r)
    lines = [
        f"Skyform rehearsal — {r['show']}",
        f"  drones {r['drones']}, {r['duration_s']:.1f} s, controller {r['controller']}, "
        f"plant {r['plant']}, wind {r['wind']}, seed {r['seed']}",
        f"  tracking error   {_stat(r['tracking_error_m'])}",
        f"  formation error  {_stat(r['formation_error_m'])}",
        f"  min separation   {_separation(r)}",
        f"  max speed        {r['max_speed_xy_mps']:.2f} m/s horizontal, "
        f"{r['max_climb_mps']:.2f} up, {r['max_descent_mps']:.2f} down; "
        f"max altitude {r['max_altitude_m']:.1f} m",
        f"  scored window    {r['window_s'][0]:.1f}–{r['window_s'][1]:.1f} s",
        f"  max acceleration {r['max_accel_mps2']:.2f} m/s²; "
        f"geofence breaches {r['geofence_breaches']}, altitude breaches {r['altitude_breaches']}",
        f"  disturbances     sensor {r['sensor']}, downwash {'on' if r['downwash'] else 'off'}, "
        f"{_spread(r.get('tau_spread'))}",
        *_autopilot(r),
        f"  sensor           floor {_cm(r.get('sensor_floor_m'))} (fix − truth), estimate "
        f"{_cm(r.get('estimate_error_m'))} (estimate − truth), latency "
        f"{_ms(r.get('latency_s'))}",
        f"  command          {_pct(r.get('ticks_at_limit'))} of ticks at a speed limit, "
        f"{_pct(r.get('accel_over'))} of steps over max_accel·dt",
        f"  wall time        {r['wall_s']:.2f} s ({r['realtime_factor']}× real time)",
    ]
    if "verdict" in r:
        v = r["verdict"]
        lines.append(
            f"  verdict          {'PASS' if v['pass'] else 'FAIL'} (judged on {v['judged_on']})"
        )
        lines.extend(f"    - {f}" for f in v.get("findings", []))
    return "\n".join(lines)


def _not_flown(r: dict[str, Any]) -> str:
    """A run that never took off: no flight figures (they would all read 0), the verdict
    and its reasons."""
    lines = [
        f"Skyform rehearsal — {r['show']}",
        f"  drones {r['drones']}, {r['duration_s']:.1f} s, controller {r['controller']}, "
        f"plant {r['plant']}, wind {r['wind']}, seed {r['seed']}",
        "  flight           none: the show was not flown",
        f"  wall time        {r['wall_s']:.2f} s",
    ]
    if "verdict" in r:
        v = r["verdict"]
        lines.append(f"  verdict          {'PASS' if v['pass'] else 'FAIL'}")
        lines.extend(f"    - {f}" for f in v.get("findings", []) if "not judged" not in f)
    return "\n".join(lines)


def _f(x: float | None, scale: float = 1.0, w: int = 7) -> str:
    return f"{'n/a':>{w}}" if x is None else f"{x * scale:{w}.2f}"


def _observer(r: dict[str, Any]) -> str:
    """The observer error cell with its unit, which depends on the plant."""
    for key, unit in (("observer_error_mps2", "m/s²"), ("observer_error_mps", "m/s")):
        x = r.get(key)
        if x is not None:
            return f"{x:>5.2f} {unit:<4}"
    return f"{'n/a':>10}"


def format_comparison(rows: list[dict[str, Any]]) -> str:
    """One table: tracking / formation RMS, p95, max (cm), min separation (m),
    command total variation (m/s per drone), observer estimate RMS error (m/s² on the
    multirotor plant, where the wind is a force; m/s on the paper plant, where it adds to
    the kinematics)."""
    head = (
        f"{'controller':<10} {'track rms':>9} {'p95':>7} {'max':>7} {'form rms':>8} "
        f"{'p95':>7} {'max':>7} {'min sep':>7} {'cmd TV':>8} {'obs err':>10}"
    )
    out = [
        head,
        f"{'':<10} {'cm':>9} {'cm':>7} {'cm':>7} {'cm':>8} {'cm':>7} {'cm':>7} "
        f"{'m':>7} {'m/s':>8} {'':>10}",
        "-" * len(head),
    ]
    for r in rows:
        t, f = r["tracking_error_m"], r["formation_error_m"]
        out.append(
            f"{r['controller']:<10} {_f(t['rms'], 100, 9)} {_f(t['p95'], 100)} "
            f"{_f(t['max'], 100)} {_f(f['rms'], 100, 8)} {_f(f['p95'], 100)} "
            f"{_f(f['max'], 100)} {_f(r['min_separation_m'])} {r['command_tv_mps']:8.1f} "
            f"{_observer(r)}"
        )
    return "\n".join(out)
