"""``admit(show)``: every admission rule over a structurally valid show."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from shared.admission.findings import AdmissionConfig, AdmissionReport, Finding
from shared.admission.kinematics import check_kinematics
from shared.errors import SkyformError
from shared.show.evaluate import CompiledShow, compile_show
from shared.show.model import Show
from shared.topology import build_graph

__all__ = ["admit", "check_ground_ends"]


def check_ground_ends(cs: CompiledShow, cfg: AdmissionConfig) -> list[Finding]:
    """Takeoff on the ground at t = 0 and landing on the ground at the home at the end."""
    out: list[Finding] = []
    homes = cs.homes
    z0 = homes[:, 2]
    bad = np.flatnonzero(np.abs(z0) > cfg.ground_tolerance)
    if bad.size:
        k = int(bad[np.argmax(np.abs(z0[bad]))])
        out.append(
            Finding(
                severity="error",
                rule="takeoff.on_ground",
                message=(
                    f"drone {k + 1} starts at z = {z0[k]:.2f} m, not on the ground "
                    f"(|z| ≤ {cfg.ground_tolerance} m at t = 0; {bad.size} drones)"
                ),
                drones=(bad[:20] + 1).tolist(),
                t=0.0,
                value=round(float(z0[k]), 4),
                limit=cfg.ground_tolerance,
                count=int(bad.size),
            )
        )
    end = cs.sample(cs.duration).pos
    dist, near = cKDTree(homes[:, :2]).query(end[:, :2])
    own = np.hypot(end[:, 0] - homes[:, 0], end[:, 1] - homes[:, 1])
    up = np.abs(end[:, 2]) > cfg.ground_tolerance
    off = np.flatnonzero(up | (np.asarray(dist) > cfg.home_tolerance))
    if off.size:
        k = int(off[np.argmax(np.asarray(dist)[off] + np.abs(end[off, 2]))])
        out.append(
            Finding(
                severity="error",
                rule="landing.at_home",
                message=(
                    f"drone {k + 1} ends {float(np.asarray(dist)[k]):.2f} m from the nearest home "
                    f"at z = {end[k, 2]:.2f} m (must land within {cfg.home_tolerance} m of a home, "
                    f"|z| ≤ {cfg.ground_tolerance} m; {off.size} drones)"
                ),
                drones=(off[:20] + 1).tolist(),
                t=round(cs.duration, 3),
                value=round(float(np.asarray(dist)[k]), 4),
                limit=cfg.home_tolerance,
                count=int(off.size),
            )
        )
    swapped = np.flatnonzero(
        (own > cfg.home_tolerance) & ~up & (np.asarray(dist) <= cfg.home_tolerance)
    )
    if swapped.size:
        k = int(swapped[0])
        out.append(
            Finding(
                severity="warning",
                rule="landing.other_home",
                message=(
                    f"drone {k + 1} lands on the home of drone {int(np.asarray(near)[k]) + 1}, "
                    f"not its own ({swapped.size} drones land on another drone's home)"
                ),
                drones=(swapped[:20] + 1).tolist(),
                t=round(cs.duration, 3),
                value=round(float(own[k]), 4),
                limit=cfg.home_tolerance,
                count=int(swapped.size),
            )
        )
    return out


def admit(
    show: Show, config: AdmissionConfig | None = None, *, source: str = "", fmt: str = ""
) -> AdmissionReport:
    """Run every rule on a show that already passed the model's structure checks.

    Pure: no I/O, no clock. Errors reject the show; warnings are kept with it.
    """
    cfg = config or AdmissionConfig()
    findings: list[Finding] = []
    cs = compile_show(show)
    try:
        build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    except SkyformError as exc:
        findings.append(
            Finding(
                severity="error", rule="structure.topology", message=exc.message, field="topology"
            )
        )
    findings.extend(check_ground_ends(cs, cfg))
    findings.extend(check_kinematics(cs, cfg))
    return AdmissionReport.from_findings(
        findings,
        name=show.name,
        drones=show.drones,
        duration=show.duration,
        source=source,
        format=fmt,
    )
