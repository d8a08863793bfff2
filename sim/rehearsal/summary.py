"""The fast rehearsal's report as a typed record (:class:`RehearsalReport`) and its JSON
form (:meth:`RehearsalReport.to_json`, the keys in field order)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["ErrorSummary", "RehearsalReport"]

ErrorSummary = dict[str, float]
"""An error distribution (m): ``rms``, ``p95`` and ``max``."""


@dataclass(frozen=True)
class RehearsalReport:
    """One rehearsal run, scored. Lengths in m, speeds in m/s, accelerations in m/s²,
    times in s, rates in Hz; minima rounded down and maxima up, so that a figure past its
    limit stays past it. ``None``: no sample (one drone has no separation, a perfect
    sensor no floor, a controller without an observer no observer error)."""

    show: str
    drones: int
    duration_s: float
    controller: str
    plant: str
    wind: str
    sensor: str
    latency_s: float  # applied: whole control steps
    sensor_floor_m: float | None  # each fix against the truth at its sample time
    estimate_error_m: float | None  # what the controllers are fed, against the truth
    downwash: bool
    tau_spread: float | None  # None: the autopilot model flies its identified response
    autopilot_params: dict[str, float | None]  # limits raised for the show, its own units
    seed: int
    rate_hz: float
    tracking_error_m: ErrorSummary
    formation_error_m: ErrorSummary
    observer_error_mps2: float | None  # velocity channel (the multirotor plants)
    observer_error_mps: float | None  # position channel (the paper plant)
    min_separation_m: float | None
    min_separation_pair: list[int]  # slots, from 1
    min_separation_t_s: float
    planned_min_separation_m: float | None
    separation_limit_m: float
    separation_violations: int
    geofence_breaches: int
    altitude_breaches: int
    window_s: list[float]  # the scored window [settle, duration]
    max_speed_xy_mps: float
    max_climb_mps: float
    max_descent_mps: float
    max_accel_mps2: float
    max_altitude_m: float
    min_altitude_m: float | None  # away from every home
    command_tv_mps: float  # the command's total variation per drone
    ticks_at_limit: float  # share of scored drone-steps with a speed clip active
    accel_over: float  # share of scored command steps over max_accel·dt
    wall_s: float
    realtime_factor: float | None

    def to_json(self) -> dict[str, Any]:
        """The JSON report: one key per field, in field order (a fresh dict)."""
        return dataclasses.asdict(self)
