"""Full-stack headless rehearsal (``skyform rehearse SHOW --wire``).

The whole system on one machine, exactly as it flies: the GCS (REST + MQTT, embedded
broker by default), the SITL with one vehicle per slot, one companion agent per vehicle
(spread over a few worker processes), all on 127.0.0.1 with OS-chosen ports.
:func:`run_wire` flies a show and returns the report (the fast rehearsal's keys plus
the wire-only figures); :mod:`sim.fullstack.cli` is the command-line face.
"""

from sim.fullstack.config import WireConfig
from sim.fullstack.orchestrator import WireError, run_wire
from sim.fullstack.summary import FullStackReport

__all__ = ["FullStackReport", "WireConfig", "WireError", "run_wire"]
