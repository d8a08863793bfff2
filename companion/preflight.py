"""Whether the autopilot is ready for a guided start, and what stops the show starting.

Pure: functions of the autopilot's :class:`~companion.autopilot.Telemetry`, the link
state and the agent's settings, given the time; none reads a clock or a socket.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.agent_config import AgentConfig
from companion.autopilot import GNSS_CLOCK_LAG_S, Flavour, Telemetry
from companion.show_slot import LoadedShow
from shared.geodesy import GeoOrigin, geodetic_to_local

__all__ = [
    "LINK_SILENCE_S",
    "FcView",
    "Inputs",
    "clock_lag_allowed",
    "missing_input",
    "not_ready",
    "preflight_inputs",
    "preflight_problem",
    "too_late",
]

LINK_SILENCE_S = 1.5  # no heartbeat / position for this long [s]: not heard / not arriving
# EKF_STATUS_REPORT / ESTIMATOR_STATUS flags a guided start needs set, and those it
# needs clear (ESTIMATOR_STATUS_FLAGS, shared by ArduPilot and PX4).
_EKF_NEEDS = ((16, "no absolute horizontal position"), (32, "no absolute vertical position"))
_EKF_BAD = ((128, "constant-position mode"), (1024, "not initialised"), (32768, "GNSS glitch"))


@dataclass(frozen=True)
class FcView:
    """The autopilot as one tick sees it: its telemetry, whether its link is up (heartbeat
    and position fresh), the handshakes done so far and its flavour."""

    tel: Telemetry
    link_ok: bool
    handshakes: int
    flavour: Flavour | None


@dataclass(frozen=True, slots=True)
class Inputs:
    """What one call sees: monotonic ``now`` [s], ``show_clock`` (now, UTC [s], on the
    clock the show runs on), the autopilot and whether the ground link is up."""

    now: float
    show_clock: float
    fc: FcView
    gcs_connected: bool = True


def clock_lag_allowed(flavour: Flavour | None) -> float:
    """How far the autopilot's UTC may lag the system's for its flavour's GNSS time
    source [s] (see companion.autopilot.GNSS_CLOCK_LAG_S)."""
    return GNSS_CLOCK_LAG_S.get(flavour, 0.0)


def too_late(ts: float | None, late_start_s: float) -> str:
    """Why a drone still on the ground at show time ``ts`` [s] must not leave it ("": it may)."""
    if ts is None or ts <= late_start_s:
        return ""
    return f"the show started {ts:.1f} s ago; a start may be at most {late_start_s:g} s late"


def not_ready(fc: FcView, now: float) -> str:
    """What the autopilot's estimate still lacks for a guided start ("": nothing): a
    heartbeat, a GNSS fix (GPS_RAW_INT), an estimator using it (ArduPilot
    EKF_STATUS_REPORT / PX4 ESTIMATOR_STATUS: absolute horizontal and vertical
    position, not in constant-position mode), and LOCAL_POSITION_NED arriving. As
    "position: <why>" or "heartbeat: <why>", for the readiness messages. ``now``:
    monotonic [s]."""
    t = fc.tel
    if not fc.link_ok and now - t.heartbeat_time >= LINK_SILENCE_S:
        return "heartbeat: none heard yet"
    if t.gps_fix is not None and t.gps_fix < 3:
        return f"position: no 3D GNSS fix yet (GPS_RAW_INT fix type {t.gps_fix})"
    flags = t.ekf_flags if t.ekf_flags is not None else t.estimator_flags
    if flags is not None:
        lacks = [what for bit, what in _EKF_NEEDS if not flags & bit]
        lacks += [what for bit, what in _EKF_BAD if flags & bit]
        if lacks:
            src = "EKF_STATUS_REPORT" if t.ekf_flags is not None else "ESTIMATOR_STATUS"
            return f"position: EKF not using GNSS yet ({src} flags 0x{flags:x}: {', '.join(lacks)})"
    if t.pos_ned is None or not fc.link_ok:  # link_ok: position fresh
        return "position: no LOCAL_POSITION_NED from the autopilot yet"
    return ""


def missing_input(t: Telemetry) -> str:
    """The pre-flight input still missing, for the readiness messages."""
    if t.battery is None:
        return "battery: no battery state yet"
    if not t.gps_ok:
        return "position: GNSS not healthy yet (SYS_STATUS)"
    return "clock: no SYSTEM_TIME yet"


def preflight_inputs(t: Telemetry, cfg: AgentConfig) -> bool:
    """Whether every input the pre-flight checks read has arrived."""
    need_time = cfg.max_clock_offset_s < math.inf and t.fc_unix is None
    return t.pos_ned is not None and t.battery is not None and t.gps_ok and not need_time


def preflight_problem(
    fc: FcView,
    now: float,
    cfg: AgentConfig,
    show: LoadedShow | None,
    show_time: float | None,
    limits_problem: str = "",
) -> str:
    """What stops this vehicle from starting its show now ("" when nothing does).

    ``now``: monotonic [s]; ``show_time``: [s] from t = 0 (None before a start);
    ``limits_problem``: the autopilot limits check's refusal ("" when none)."""
    t = fc.tel
    if not fc.link_ok:
        why = not_ready(fc, now)
        if why.startswith("heartbeat:") or not why:
            return "no flight-controller link"
        return f"autopilot not ready: no {why}"
    why = not_ready(fc, now)
    if why:
        return f"autopilot not ready: {why.split(': ', 1)[-1]}"
    if limits_problem:
        return limits_problem
    if not t.gps_ok:
        fix = f", GPS_RAW_INT fix type {t.gps_fix}" if t.gps_fix is not None else ""
        return f"no position fix (SYS_STATUS: GNSS not healthy{fix})"
    if t.battery is not None and t.battery < cfg.low_battery + 0.1:
        return f"battery {t.battery:.0%} too low to start"
    if t.pos_ned is None:
        return "not at the planned home (no local position)"
    moved = math.hypot(t.pos_ned[0], t.pos_ned[1])
    if moved > cfg.home_tolerance_m:
        return (
            f"not at the planned home: {moved:.1f} m from where the autopilot's local"
            f" position starts (at most {cfg.home_tolerance_m:g} m)"
        )
    off_home = _distance_from_home(t, show)
    if off_home is not None and off_home > cfg.home_tolerance_m:
        assert show is not None
        return (
            f"{off_home:.1f} m from slot {show.slot}'s planned home"
            f" (fix placed through the show's origin; at most {cfg.home_tolerance_m} m)"
        )
    clock = _clock_problem(fc, cfg)
    if clock:
        return clock
    # Taking off later would meet the formation mid-show, across its paths.
    return too_late(show_time, cfg.late_start_s)


def _clock_problem(fc: FcView, cfg: AgentConfig) -> str:
    est = fc.tel.clock_estimate()
    off = None if est is None else est.offset
    if cfg.clock_source == "system" and est is not None and off is not None:
        lim = cfg.max_clock_offset_s
        lag = clock_lag_allowed(fc.flavour)
        how = (
            f" (± {est.uncertainty * 1000:.0f} ms, by TIMESYNC)" if est.source == "timesync" else ""
        )
        if off > lim + lag:
            allowed = f" ({lim * 1000:.0f} + {lag * 1000:.0f} ms GNSS-time lag of {fc.flavour})"
            return (
                f"clock not synced: offset {off * 1000:.0f} ms{how} >"
                f" {(lim + lag) * 1000:.0f} ms" + (allowed if lag else "")
            )
        if off < -lim:
            return f"clock not synced: offset {off * 1000:.0f} ms{how} < {-lim * 1000:.0f} ms"
    if off is None and cfg.max_clock_offset_s < math.inf:
        return "clock not synced: no SYSTEM_TIME from the autopilot"
    return ""


def _distance_from_home(t: Telemetry, show: LoadedShow | None) -> float | None:
    """Horizontal distance [m] of the autopilot's geodetic fix from this slot's home,
    where the show has an origin (else None: a local-frame show trusts the pad).
    The local position alone cannot tell: it is relative to where the autopilot
    booted, so a drone on the wrong pad reads 0 there."""
    geo = t.geodetic()
    origin = show.cs.show.origin if show is not None else None
    if show is None or origin is None or geo is None:
        return None
    here = geodetic_to_local(GeoOrigin(origin.lat, origin.lon, origin.alt_amsl), *geo)
    x, y, _ = show.cs.axes.from_north(here)
    return math.hypot(float(x) - show.home_t[0], float(y) - show.home_t[1])
