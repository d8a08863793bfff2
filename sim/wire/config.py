"""What one full-stack rehearsal runs (the ``--wire`` options)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sim.wire.faults import Kill

__all__ = ["WireConfig", "default_workers"]


def default_workers(n: int) -> int:
    """Agent processes: two (one per core) up to 40 drones, then one more per 40, at most 6."""
    return max(1, min(6, max(2, -(-n // 40)))) if n > 1 else 1


@dataclass(frozen=True)
class WireConfig:
    """Times in s, rates in Hz; ``mqtt`` is ``embedded`` (inside the GCS), ``process``
    (an amqtt broker in its own process: the benchmark's CPU split) or ``mqtt://HOST:PORT``."""

    wind: str = "none"
    seed: int = 0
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
    sitl_params: dict[str, float] = field(default_factory=dict)
    record_hz: float = 25.0
    settle_s: float = 2.0
    compare_fast: bool = True
    land_timeout_s: float = 60.0  # after the show's end, for every vehicle to be down
    workdir: Path | None = None  # keeps the GCS database and the track; default a temp dir
    progress: Callable[[str], None] | None = None
