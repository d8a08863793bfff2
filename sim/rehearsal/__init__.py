"""The fast rehearsal: the whole fleet flown in simulated time (:mod:`sim.rehearsal.engine`),
scored (:mod:`~sim.rehearsal.metrics`), judged (:mod:`~sim.rehearsal.verdict`), reported
(:mod:`~sim.rehearsal.text`) and drawn (:mod:`~sim.rehearsal.plots`)."""

from sim.rehearsal.engine import RehearsalConfig, RehearsalResult, rehearse
from sim.rehearsal.observer import observer_channel
from sim.rehearsal.planned import AIRBORNE_Z, PlannedSeparation, planned_separation
from sim.rehearsal.summary import RehearsalReport

__all__ = [
    "AIRBORNE_Z",
    "PlannedSeparation",
    "RehearsalConfig",
    "RehearsalReport",
    "RehearsalResult",
    "observer_channel",
    "planned_separation",
    "rehearse",
]
