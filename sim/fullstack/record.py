"""What the scorer reads of a full-stack run, and what it gives back.

The orchestrator (:mod:`sim.fullstack.orchestrator`) flies the show and keeps a
:class:`FlightRecord`; the scorer (:mod:`sim.fullstack.collect`) reads it and returns a
:class:`Scored`: the report and the recordings the plot draws. Neither module imports the
other's internals.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from shared.show.evaluate import CompiledShow
    from shared.show.model import Show
    from sim.fullstack.config import WireConfig
    from sim.fullstack.summary import FullStackReport
    from sim.rehearsal import RehearsalResult

__all__ = ["FlightRecord", "Scored"]


class FlightRecord(Protocol):
    """A flown run's facts. Times: ``*_utc`` UTC seconds, ``t_*_post`` host monotonic
    seconds of the REST calls, ``rest_ms`` round trips in ms."""

    show: Show
    cs: CompiledShow
    cfg: WireConfig
    n: int
    start_utc: float | None
    faults: list[dict[str, Any]]
    refused: dict[str, Any] | None
    interrupted: bool
    interrupted_utc: float | None
    t_load_post: float
    t_start_post: float
    rest_ms: dict[str, float]
    events: list[dict[str, Any]]


@dataclass
class Scored:
    """The scorer's answer: the ``report`` and ``recordings``, ``"wire"`` (the
    flown paths from the SITL's true states, show frame, 0..duration) and, with the fast
    comparison, ``"fast"`` (the fast rehearsal of the same show and seed)."""

    report: FullStackReport
    recordings: dict[str, RehearsalResult] = field(default_factory=dict)
