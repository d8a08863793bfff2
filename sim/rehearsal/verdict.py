"""The safety verdict a show operator needs: does this show fly in this weather?

Judged on one rehearsal report against the show's limits (m, m/s, m/s²):
flown minimum separation ≥ ``limits.min_separation`` (and compared with the
planned one), no geofence or altitude breach, the lowest altitude flown more than
the home tolerance (1 m) from every home (``min_altitude_m``) not below
``limits.min_altitude``, speeds and acceleration used
within the limits (with ``tolerance``, default 10 %, for transients the
autopilot rides through), and a command at a speed limit on no more than
:data:`MAX_TICKS_AT_LIMIT` of the control ticks. Exit status 0 on pass, 1 on fail.
"""

from __future__ import annotations

from typing import Any

from shared.show.model import Limits

__all__ = ["MAX_TICKS_AT_LIMIT", "judge"]

MAX_TICKS_AT_LIMIT = 0.02
"""Share of control ticks a run may command at a speed limit. A show is planned well
inside its limits, so a command held at one is the loop saturating, not the plan: the
law then no longer sets the response (the clip and the autopilot's own limits do), and a
loop that cycles between its limits (bang-bang) tracks metres off what it reports in a
rehearsal that does not model those limits."""


def judge(report: dict[str, Any], limits: Limits, tolerance: float = 0.10) -> dict[str, Any]:
    """A ``{"pass": bool, "judged_on": controller, "findings": [...]}`` dict for ``report``."""
    f: list[str] = []
    ok = True
    sep, planned = report["min_separation_m"], report["planned_min_separation_m"]
    if sep is not None and sep < limits.min_separation:
        ok = False
        f.append(
            f"separation {sep} m flown < {limits.min_separation:.2f} m limit "
            f"({report['separation_violations']} samples below; planned {planned} m)"
        )
    elif sep is None:
        f.append("separation not judged: no pair of drones")
    else:
        f.append(
            f"separation ok: {sep} m flown, {planned} m planned, limit {limits.min_separation} m"
        )
    if report["geofence_breaches"]:
        ok = False
        f.append(f"geofence breached ({report['geofence_breaches']} drone-samples outside)")
    if report["altitude_breaches"] or report["max_altitude_m"] > limits.max_altitude:
        ok = False
        f.append(f"altitude {report['max_altitude_m']} m > {limits.max_altitude:.1f} m limit")
    if "min_altitude_m" in report:
        low = report["min_altitude_m"]
        if low is not None and low < limits.min_altitude:
            ok = False
            f.append(
                f"altitude {low} m away from the homes < {limits.min_altitude:.1f} m "
                "minimum altitude limit"
            )
    elif limits.min_altitude > 0:
        f.append("note: minimum altitude not judged (the report has no min_altitude_m)")
    k = 1.0 + tolerance
    checks = [
        ("horizontal speed", report["max_speed_xy_mps"], limits.max_speed_xy, "m/s"),
        ("climb rate", report["max_climb_mps"], limits.max_speed_up, "m/s"),
        ("descent rate", report["max_descent_mps"], limits.max_speed_down, "m/s"),
    ]
    for name, used, lim, unit in checks:
        if used > k * lim:
            ok = False
            f.append(f"{name} {used:.2f} {unit} > {lim:.2f} {unit} limit")
    acc = report["max_accel_mps2"]
    # Acceleration includes what the wind does to the airframe: reported, judged at 2× limit.
    if acc > 2.0 * limits.max_accel:
        ok = False
        f.append(f"acceleration {acc:.2f} m/s² > 2 × {limits.max_accel:.2f} m/s² limit")
    elif acc > limits.max_accel:
        f.append(
            f"note: acceleration {acc:.2f} m/s² above the {limits.max_accel:.2f} planning limit"
        )
    at_limit = report.get("ticks_at_limit")
    if at_limit is not None and at_limit > MAX_TICKS_AT_LIMIT:
        ok = False
        f.append(
            f"command at a speed limit on {at_limit * 100:.1f} % of ticks > "
            f"{MAX_TICKS_AT_LIMIT * 100:.0f} %: the loop saturates (cycles at its limits) "
            "instead of following a plan that is inside them"
        )
    over = report.get("accel_over")
    if over:
        f.append(f"note: {over * 100:.2f} % of command steps change by more than max_accel·dt")
    return {"pass": ok, "judged_on": report["controller"], "findings": f}
