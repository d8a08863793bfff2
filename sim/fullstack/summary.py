"""The full-stack rehearsal's report as a typed record (:class:`FullStackReport`) and its
JSON form (:meth:`FullStackReport.to_json`, the keys in field order)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

__all__ = ["FullStackReport"]


@dataclass(frozen=True)
class FullStackReport:
    """One full-stack run, scored from the SITL's true states. The fast rehearsal's figures
    under the same names and units (lengths m, speeds m/s, times s; minima rounded down,
    maxima up), ``None`` where the stack has no such figure (the observer's estimates stay
    on board, the latency is the stack's own); then the figures only a full-stack run has,
    each section a JSON object. ``fast_comparison``: None when the fast rehearsal was not
    run beside it (the JSON then has no such key)."""

    mode: str  # "wire"
    show: str
    drones: int
    duration_s: float
    controller: str
    plant: str
    wind: str
    sensor: str
    downwash: bool
    tau_spread: float
    seed: int
    rate_hz: float
    api: str  # the agents' autopilot back end
    tracking_error_m: dict[str, float]
    formation_error_m: dict[str, float]
    min_separation_m: float | None
    min_separation_pair: list[int]
    min_separation_t_s: float
    planned_min_separation_m: float | None
    separation_limit_m: float
    separation_violations: int
    geofence_breaches: int
    altitude_breaches: int
    window_s: list[float]
    max_speed_xy_mps: float
    max_climb_mps: float
    max_descent_mps: float
    max_accel_mps2: float
    max_altitude_m: float
    min_altitude_m: float | None
    observer_error_mps2: float | None
    observer_error_mps: float | None
    latency_s: float | None
    command_tv_mps: float | None
    wall_s: float
    realtime_factor: float | None  # simulated seconds per host second
    flown: bool
    start_refused: dict[str, Any] | None  # the GCS's refusal, as it said it
    interrupted: bool
    interrupted_at_s: float | None  # show time of the Ctrl-C
    landed: dict[str, Any]
    loop_deadline_misses: dict[str, Any]
    neighbour_packets: dict[str, Any]
    command_latency_ms: dict[str, Any]
    agents: dict[str, Any]
    faults: list[dict[str, Any]]
    sitl: dict[str, Any]
    cpu: dict[str, Any]
    fast_comparison: dict[str, Any] | None
    events: list[dict[str, Any]]

    def to_json(self) -> dict[str, Any]:
        """The JSON report: one key per field in field order, ``fast_comparison`` left out
        when there is none (a fresh dict)."""
        doc = dataclasses.asdict(self)
        if doc["fast_comparison"] is None:
            del doc["fast_comparison"]
        return doc
