"""The agent's failsafes as pure predicates: state, telemetry and time in, a trip out.

Each returns a :class:`Trip` (what tripped, in words, and how the agent responds) or
None; the agent core (:mod:`companion.core`) turns a trip into lifecycle events and
autopilot commands. None reads a clock, a socket or the autopilot.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from companion.autopilot import Telemetry
from companion.lifecycle import Phase
from companion.safety import Fence, predicted_breach
from shared.show.model import Show

__all__ = [
    "PILOT_WATCH",
    "Response",
    "Trip",
    "disarmed_under_us",
    "fc_link_lost",
    "geofence_or_altitude",
    "ground_link_lost",
    "land_stalled",
    "low_battery",
    "on_ground",
    "pilot_took_over",
    "stand_off_trip",
    "touchdown",
]

# Phases in which the agent flies the vehicle (or waits on the autopilot's own hold,
# land or return): an autopilot found in a pilot's stick mode there was taken over.
PILOT_WATCH = (Phase.TAKEOFF, Phase.SHOW, Phase.HOLD, Phase.LANDING, Phase.RTL)
_ARMED_WATCH = (Phase.ARMED, Phase.TAKEOFF, Phase.SHOW)


class Response(enum.StrEnum):
    REPORT = "report"  # reported, nothing commanded
    LAND = "land"
    HOLD = "hold"
    HOLD_THEN_LAND = "hold then land"  # hold now, land after ``hold_then_land_s``
    STAND_OFF = "stand off"  # a pilot flies it: nothing more is sent
    DISARMED = "disarmed"  # nothing left to command: ends as landed


@dataclass(frozen=True)
class Trip:
    reason: str
    response: Response


def low_battery(tel: Telemetry, threshold: float) -> Trip | None:
    """Land below ``threshold`` (0..1) of the battery remaining."""
    if tel.battery is None or tel.battery >= threshold:
        return None
    return Trip(f"low battery {tel.battery:.0%}", Response.LAND)


def geofence_or_altitude(
    pos: np.ndarray, vel: np.ndarray, horizon_s: float, show: Show, fence: Fence | None
) -> Trip | None:
    """Hold then land when ``pos + vel·horizon_s`` (local [m], [m/s], [s]) leaves the
    fence or the altitude band (:func:`companion.safety.predicted_breach`)."""
    why = predicted_breach(pos, vel, horizon_s, show, fence)
    return Trip(why, Response.HOLD_THEN_LAND) if why else None


def ground_link_lost(
    lost_since: float | None, now: float, timeout_s: float, policy: str
) -> Trip | None:
    """The lost-GCS policy ("continue", "hold", "land") once the ground link has been down
    since ``lost_since`` (monotonic [s], None: up) for more than ``timeout_s``."""
    if lost_since is None or now - lost_since <= timeout_s or policy == "continue":
        return None
    return Trip("ground link lost", Response.HOLD if policy == "hold" else Response.LAND)


def fc_link_lost(link_ok: bool, was_ok: bool, flying: bool) -> Trip | None:
    """The flight-controller link went down while flying (reported once, at the loss)."""
    if link_ok or not was_ok or not flying:
        return None
    return Trip("flight-controller link lost", Response.REPORT)


def pilot_took_over(mode: str, phase: Phase, piloted: bool) -> Trip | None:
    """The autopilot is in a pilot's stick mode (position, altitude, stabilised, …),
    which neither the agent nor an autopilot failsafe selects: a pilot took the vehicle
    over (a GCS mode change, the RC mode switch). The agent stands off: no setpoint or
    command until the GCS commands it. ``piloted``: already standing off."""
    if mode != "manual" or piloted or phase not in PILOT_WATCH:
        return None
    return stand_off_trip(phase)


def stand_off_trip(phase: Phase) -> Trip:
    """A pilot's stick mode found in ``phase``: the agent stands off."""
    why = f"pilot took control in {phase} (autopilot in a manual mode): agent stands off"
    return Trip(why, Response.STAND_OFF)


def on_ground(tel: Telemetry, ground_alt_m: float, ground_speed: float) -> bool:
    """The autopilot's landed state; without one (no EXTENDED_SYS_STATE), disarmed
    within ``ground_alt_m`` [m] of home and slower than ``ground_speed`` [m/s]."""
    if tel.landed is not None:
        return tel.landed
    if tel.armed or tel.pos_ned is None or tel.vel_ned is None:
        return False
    return abs(tel.pos_ned[2]) < ground_alt_m and math.hypot(*tel.vel_ned) < ground_speed


def disarmed_under_us(
    tel: Telemetry, phase: Phase, armed_seen: bool, ground_alt_m: float, ground_speed: float
) -> Trip | None:
    """The vehicle disarmed while the agent flew it (the autopilot's auto-disarm, a
    crash, the pilot's kill switch), having reported armed since this flight's arm
    (``armed_seen``): stop commanding, report, end as landed."""
    if phase not in _ARMED_WATCH or tel.armed or not armed_seen:
        return None
    where = "on the ground" if on_ground(tel, ground_alt_m, ground_speed) else "in the air"
    return Trip(f"disarmed in {phase}, {where} (not commanded)", Response.DISARMED)


def touchdown(phase: Phase, tel: Telemetry, ground_alt_m: float, ground_speed: float) -> str:
    """Why a landing of any kind is over ("": it is not): disarmed on the ground."""
    if phase not in (Phase.LANDING, Phase.RTL, Phase.HOLD) or tel.armed:
        return ""
    if not on_ground(tel, ground_alt_m, ground_speed):
        return ""
    if tel.landed is None:
        return "disarmed, low and still (no landed state from the autopilot)"
    return "landed and disarmed"


def land_stalled(tel: Telemetry, asked: float | None, now: float, retry_s: float) -> bool:
    """Landing, but the autopilot is not in land mode (the command's acks lost, or it was
    refused) ``retry_s`` [s] after the last land was asked at ``asked`` (monotonic [s])."""
    return tel.mode != "land" and not tel.landed and (asked is None or now - asked >= retry_s)
