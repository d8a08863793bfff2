"""``admit(show)``: every admission rule over a structurally valid show."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from shared.admission.findings import AdmissionConfig, AdmissionReport, Finding
from shared.admission.kinematics import check_kinematics
from shared.errors import SkyformError
from shared.frames import F64
from shared.show.evaluate import CompiledShow, compile_show
from shared.show.model import Show
from shared.text import counted
from shared.topology import build_graph

__all__ = ["admit", "check_ground_ends"]


def _close_pairs(xy: F64, r: float) -> tuple[NDArray[np.intp], F64]:
    """Pairs (P, 2) of points (N, 2) closer than r (m) horizontally, and their distances."""
    if len(xy) < 2:
        return np.empty((0, 2), dtype=np.intp), np.empty(0)
    pairs = cKDTree(xy).query_pairs(r, output_type="ndarray")
    d = np.hypot(*(xy[pairs[:, 0]] - xy[pairs[:, 1]]).T) if len(pairs) else np.empty(0)
    keep = d < r
    return pairs[keep], d[keep]


def _n(k: int, what: str) -> str:
    return f"{k} {what}" if k == 1 else f"{k} {what}s"


def check_ground_ends(cs: CompiledShow, cfg: AdmissionConfig) -> list[Finding]:
    """Takeoff on the ground at t = 0, homes apart, landing on a free home at the end.

    Separation leaves out a pair with both drones on the ground, so two drones sharing
    a home (or parked closer than ``ground_spacing``) at t = 0, or touching down on one
    spot, are caught here: homes and touchdown points are held ``ground_spacing`` apart
    (horizontal, m), and no two drones may end on the same home.
    """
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
                    f"(|z| ≤ {cfg.ground_tolerance} m at t = 0; {counted(int(bad.size), 'drone')})"
                ),
                drones=(bad[:20] + 1).tolist(),
                t=0.0,
                value=round(float(z0[k]), 4),
                limit=cfg.ground_tolerance,
                count=int(bad.size),
            )
        )
    pairs, pd = _close_pairs(homes[:, :2], cfg.ground_spacing)
    if len(pairs):
        j = int(np.argmin(pd))
        a, b = (int(x) + 1 for x in pairs[j])
        involved = np.unique(pairs)
        out.append(
            Finding(
                severity="error",
                rule="takeoff.home_spacing",
                message=(
                    f"drones {a} and {b} start {pd[j]:.2f} m apart, closer than "
                    f"ground_spacing = {cfg.ground_spacing} m ({_n(len(pairs), 'pair')} of homes)"
                ),
                drones=(involved[:20] + 1).tolist(),
                t=0.0,
                value=round(float(pd[j]), 4),
                limit=cfg.ground_spacing,
                count=len(pairs),
            )
        )
    end = cs.sample(cs.duration).pos
    dq, nq = cKDTree(homes[:, :2]).query(end[:, :2])
    dist, near = np.asarray(dq, dtype=np.float64), np.asarray(nq, dtype=np.intp)
    own = np.hypot(end[:, 0] - homes[:, 0], end[:, 1] - homes[:, 1])
    up = np.abs(end[:, 2]) > cfg.ground_tolerance
    off = np.flatnonzero(up | (dist > cfg.home_tolerance))
    if off.size:
        k = int(off[np.argmax(dist[off] + np.abs(end[off, 2]))])
        out.append(
            Finding(
                severity="error",
                rule="landing.at_home",
                message=(
                    f"drone {k + 1} ends {float(dist[k]):.2f} m from the nearest home "
                    f"at z = {end[k, 2]:.2f} m (must land within {cfg.home_tolerance} m of a home, "
                    f"|z| ≤ {cfg.ground_tolerance} m; {counted(int(off.size), 'drone')})"
                ),
                drones=(off[:20] + 1).tolist(),
                t=round(cs.duration, 3),
                value=round(float(dist[k]), 4),
                limit=cfg.home_tolerance,
                count=int(off.size),
            )
        )
    occupied, f = _occupied(end, dist, near, up, cfg, cs.duration)
    if f is not None:
        out.append(f)
    swapped = np.flatnonzero(
        (own > cfg.home_tolerance) & ~up & (dist <= cfg.home_tolerance) & ~occupied
    )
    if swapped.size:
        k = int(swapped[0])
        out.append(
            Finding(
                severity="warning",
                rule="landing.other_home",
                message=(
                    f"drone {k + 1} lands on the home of drone {int(near[k]) + 1}, "
                    f"not its own ({counted(int(swapped.size), 'drone')} land on another "
                    "drone's home)"
                ),
                drones=(swapped[:20] + 1).tolist(),
                t=round(cs.duration, 3),
                value=round(float(own[k]), 4),
                limit=cfg.home_tolerance,
                count=int(swapped.size),
            )
        )
    return out


def _occupied(
    end: F64,
    dist: F64,
    near: NDArray[np.intp],
    up: NDArray[np.bool_],
    cfg: AdmissionConfig,
    t_end: float,
) -> tuple[NDArray[np.bool_], Finding | None]:
    """Drones ending on the ground closer than ground_spacing, or on one home (mask, finding).

    ``dist``/``near``: each end point's distance to, and index of, its nearest home.
    """
    n = len(end)
    occupied = np.zeros(n, dtype=bool)
    landed = np.flatnonzero(~up)
    pairs, pd = _close_pairs(end[landed, :2], cfg.ground_spacing)
    pairs = landed[pairs]
    occupied[pairs.ravel()] = True
    at_home = landed[dist[landed] <= cfg.home_tolerance]
    homes_used, counts = np.unique(near[at_home], return_counts=True)
    shared = at_home[np.isin(near[at_home], homes_used[counts > 1])]
    occupied[shared] = True
    if not occupied.any():
        return occupied, None
    if len(pairs):
        j = int(np.argmin(pd))
        a, b = (int(x) for x in pairs[j])
        value = float(pd[j])
        what = f"touch down {value:.2f} m apart (ground_spacing = {cfg.ground_spacing} m)"
    else:
        h = int(near[shared[0]])
        a, b = (int(x) for x in shared[near[shared] == h][:2])
        value = float(np.hypot(*(end[a, :2] - end[b, :2])))
        what = f"both land on the home of drone {h + 1} ({value:.2f} m apart)"
    idx = np.flatnonzero(occupied)
    return occupied, Finding(
        severity="error",
        rule="landing.occupied",
        message=(
            f"drones {a + 1} and {b + 1} {what}: a drone would land on another "
            f"({_n(idx.size, 'drone')} on occupied spots)"
        ),
        drones=(idx[:20] + 1).tolist(),
        t=round(t_end, 3),
        value=round(value, 4),
        limit=cfg.ground_spacing,
        count=int(idx.size),
    )


def admit(
    show: Show, config: AdmissionConfig | None = None, *, source: str = "", fmt: str = ""
) -> AdmissionReport:
    """Run every rule on a show that already passed the model's structure checks.

    Pure: no I/O, no clock. Errors reject the show; warnings are kept with it.
    """
    cfg = config or AdmissionConfig()
    findings: list[Finding] = []
    # Keyframes a hair apart (1e-200 s) give speeds that overflow to inf and 0 · inf = NaN:
    # those breach every limit (NaN counts as a breach, see Worst), so numpy's warnings
    # about them say nothing the findings do not, and went to the user's terminal.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        cs = compile_show(show)
        try:
            build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
        except SkyformError as exc:
            findings.append(
                Finding(
                    severity="error",
                    rule="structure.topology",
                    message=exc.message,
                    field="topology",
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
