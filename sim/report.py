"""Human-readable rehearsal reports (the JSON report is the dict itself)."""

from __future__ import annotations

from typing import Any

__all__ = ["format_comparison", "format_report"]


def _stat(d: dict[str, float]) -> str:
    return (
        f"rms {d['rms'] * 100:6.2f} cm  p95 {d['p95'] * 100:6.2f} cm  max {d['max'] * 100:6.2f} cm"
    )


def _m(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f} m"


def format_report(r: dict[str, Any]) -> str:
    lines = [
        f"Skyform rehearsal — {r['show']}",
        f"  drones {r['drones']}, {r['duration_s']:.1f} s, controller {r['controller']}, "
        f"plant {r['plant']}, wind {r['wind']}, seed {r['seed']}",
        f"  tracking error   {_stat(r['tracking_error_m'])}",
        f"  formation error  {_stat(r['formation_error_m'])}",
        f"  min separation   {_m(r['min_separation_m'])} flown "
        f"(slots {r['min_separation_pair'][0]}-{r['min_separation_pair'][1]} "
        f"at t={r['min_separation_t_s']:.1f} s), {_m(r['planned_min_separation_m'])} planned",
        f"  max speed        {r['max_speed_xy_mps']:.2f} m/s horizontal, "
        f"{r['max_climb_mps']:.2f} up, {r['max_descent_mps']:.2f} down; "
        f"max altitude {r['max_altitude_m']:.1f} m",
        f"  scored window    {r['window_s'][0]:.1f}–{r['window_s'][1]:.1f} s",
        f"  wall time        {r['wall_s']:.2f} s ({r['realtime_factor']}× real time)",
    ]
    if "verdict" in r:
        v = r["verdict"]
        lines.append(f"  verdict          {'PASS' if v['pass'] else 'FAIL'}")
        lines.extend(f"    - {f}" for f in v.get("findings", []))
    return "\n".join(lines)


def format_comparison(rows: list[dict[str, Any]]) -> str:
    head = (
        f"{'controller':<10} {'track rms':>10} {'p95':>8} {'max':>8} "
        f"{'form rms':>9} {'min sep':>8} {'cmd TV':>8}"
    )
    out = [head, "-" * len(head)]
    for r in rows:
        t, f = r["tracking_error_m"], r["formation_error_m"]
        sep = r["min_separation_m"]
        out.append(
            f"{r['controller']:<10} {t['rms'] * 100:8.2f}cm {t['p95'] * 100:6.2f}cm "
            f"{t['max'] * 100:6.2f}cm {f['rms'] * 100:7.2f}cm "
            f"{(sep if sep is not None else float('nan')):7.2f}m {r['command_tv_mps']:8.1f}"
        )
    return "\n".join(out)
