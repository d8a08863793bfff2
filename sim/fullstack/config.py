"""What one full-stack rehearsal runs (the ``--wire`` options)."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from shared.show.model import Show
from sim.fullstack.faults import Kill

__all__ = ["WireConfig", "default_workers", "show_params"]


AGENTS_PER_WORKER = 25


def default_workers(n: int) -> int:
    """Agent processes: one per core, and more for large fleets (one per 25 agents, at
    most two per core, at most 6; never more than drones). Within a worker the agents'
    tick phases are spread over the period. Measured at 100 drones on this 2-core
    machine with other jobs running (load 3-4): 2 workers missed 8.9-15 % of deadlines,
    4 workers 0.9-2.9 % (10 % once) at the same CPU per drone: a worker of 25 agents has
    half the tick burst of one of 50, and a process preempted by another job delays
    fewer agents."""
    cores = os.cpu_count() or 1
    return max(1, min(n, 6, 2 * cores, max(cores, -(-n // AGENTS_PER_WORKER))))


def show_params(show: Show, flavour: str) -> dict[str, float]:
    """The autopilot's velocity limits raised to what the show's limits allow, as an
    operator sets them for a show: with PX4's default MPC_Z_VEL_MAX_DN (1.5 m/s) a
    plan descending at 1.7 m/s falls behind by metres (the --wire tracking spikes)."""
    lim = show.limits
    if flavour == "px4":
        return {
            "MPC_XY_VEL_MAX": max(12.0, lim.max_speed_xy),
            "MPC_Z_VEL_MAX_UP": max(3.0, lim.max_speed_up),
            "MPC_Z_VEL_MAX_DN": max(1.5, lim.max_speed_down),
        }
    return {  # ArduPilot, cm/s
        "WPNAV_SPEED": max(1200.0, lim.max_speed_xy * 100.0),
        "WPNAV_SPEED_UP": max(300.0, lim.max_speed_up * 100.0),
        "WPNAV_SPEED_DN": max(150.0, lim.max_speed_down * 100.0),
    }


@dataclass(frozen=True)
class WireConfig:
    """Times in s, rates in Hz; ``mqtt`` is ``embedded`` (inside the GCS), ``process``
    (an amqtt broker in its own process: the benchmark's CPU split) or ``mqtt://HOST:PORT``."""

    wind: str = "none"
    seed: int = 0
    # the SITL's position telemetry through this sensor (shared.sensors), and the agents
    # told so: each runs the estimator on it, as the fast rehearsal's controllers do
    sensor: str = "none"
    mqtt: str = "embedded"
    api: str = "pymavlink"
    loss: float = 0.0
    kills: tuple[Kill, ...] = ()
    restart_gcs_s: float | None = None
    clock_offsets_ms: tuple[tuple[int, float], ...] = ()
    speedup: float = 1.0
    rate: float = 50.0
    workers: int | None = None
    lead_s: float = 8.0  # start this long after the start command (arm + take off first)
    flavour: str = "px4"
    sitl_params: dict[str, float] = field(default_factory=dict)  # over show_params()
    record_hz: float = 25.0
    sitl_hz: float = 25.0  # the SITL's tick (plant step and telemetry) rate
    settle_s: float = 2.0
    compare_fast: bool = True
    land_timeout_s: float = 60.0  # after the show's end, for every vehicle to be down
    workdir: Path | None = None  # keeps the GCS database and the track; default a temp dir
    log_dir: Path | None = None  # each agent's control log and tlog (companion/control_log.py)
    progress: Callable[[str], None] | None = None
