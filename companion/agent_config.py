"""What ``skyform agent`` takes (:class:`AgentConfig`) and the show id agents agree on."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from companion.autopilot import FcUrl
from companion.neighbours import Peer
from shared.show.reference import AIR_FLOOR_ACCEL, AIR_FLOOR_BLEND_M, AIR_FLOOR_M

__all__ = ["MAX_START_AHEAD_S", "AgentConfig", "GcsPolicy", "show_id_of"]

GcsPolicy = Literal["continue", "hold", "land"]
# A start further ahead than this [s] is refused (the GCS's start, ``--start-at``).
MAX_START_AHEAD_S = 86400.0


def show_id_of(show_json: str) -> int:
    """A 32-bit show id: the first four bytes of SHA-256 of the show text."""
    return int.from_bytes(hashlib.sha256(show_json.encode()).digest()[:4], "little")


@dataclass
class AgentConfig:
    """Everything ``skyform agent`` takes (seconds, metres, Hz)."""

    sysid: int
    fc: FcUrl
    api: Literal["pymavlink", "mavsdk"] = "pymavlink"
    autopilot: Literal["auto", "ardupilot", "px4"] = "auto"
    bind: tuple[str, int] = ("127.0.0.1", 0)
    peers: dict[int, Peer] | Literal["auto"] | None = "auto"
    rate: float = 50.0
    log_dir: Path | None = None
    gcs_policy: GcsPolicy = "continue"
    gcs_timeout_s: float = 5.0
    max_clock_offset_s: float = 0.05
    clock_source: Literal["system", "fc"] = "system"
    low_battery: float = 0.20
    home_tolerance_m: float = 2.0
    air_floor_m: float = AIR_FLOOR_M  # reference altitude floor while airborne in the show
    air_floor_blend_m: float = AIR_FLOOR_BLEND_M  # the plan joins the floor within ± this [m]
    air_floor_accel: float = AIR_FLOOR_ACCEL  # the floor join asks at most this [m/s²]
    breach_horizon_s: float = 1.5
    hold_then_land_s: float = 2.0
    takeoff_timeout_s: float = 30.0
    # Touchdown without a landed state (an autopilot that sends no EXTENDED_SYS_STATE):
    # disarmed, within this of the home's altitude and slower than this [m, m/s].
    ground_alt_m: float = 1.0
    ground_speed: float = 0.5
    # How long the start waits for the autopilot to be ready (heartbeat, streams, its
    # estimator using GNSS, a position, battery, UTC) before the pre-flight names what is
    # missing [s]: ArduCopter's EKF takes ~40 s after boot to use GNSS.
    connect_timeout_s: float = 120.0
    # Design the law for the autopilot flown (shared.control.design) from the parameters
    # read at pre-flight: its shaping lag and limits, its own loop closing step 2. On by
    # default on the command line; the wire rehearsal's SITL flies a first-order velocity
    # loop, which the default gains are tuned for.
    design_law: bool = False
    # The autopilot's guided/offboard limits against the show's (see companion.limits.check_limits):
    # "warn" logs a gap, "check" also refuses a show whose plan needs more than the
    # autopilot allows, "set" raises every limit below the show's to it (restored after).
    autopilot_limits: Literal["warn", "check", "set"] = "warn"
    land_retry_s: float = 3.0  # landing but the autopilot not in land mode: ask again
    arm_lead_s: float = 30.0  # arm and take off this long before t = 0, not at the command
    max_start_ahead_s: float = MAX_START_AHEAD_S  # a start further ahead is refused
    # How far into the show [s of show time] a drone may still leave the ground. A start
    # received later is refused; a start sequence still on the ground later (waiting for
    # telemetry, a slow arm) stands down rather than climb into the formation mid-show.
    # The show's first seconds are on the ground at the homes: a second late is harmless.
    late_start_s: float = 2.0
    # A one-shot run (standalone: one show, no GCS to retry): exit once landed, or with
    # status 1 when its start is refused (nobody else would tell the operator).
    exit_when_landed: bool = True
    controller: str = "smdo-dsc"
    # What the autopilot's position telemetry is (shared.sensors: a preset or a spec
    # string). "none": taken as it comes, the law stepped on each sample at its sample
    # time; otherwise an estimator (shared.control.estimator, the rehearsal's) fuses each
    # sample at its own time and carries it to the loop time, the law stepped every tick.
    sensor: str = "none"
    reference_block: int = 50  # ticks of show reference sampled at once (0: exact each tick)
    # Where in the control period this agent ticks (0..1): ticks sit on a grid of the
    # monotonic clock at (k + phase) · period, so agents sharing a CPU that are given
    # spread phases take turns instead of all waking at the same instant.
    phase: float = 0.0
