"""Helpers of the SITL tests alone: the usual one-vehicle fleet, Hypothesis settings for a busy
machine. The client and ``eventually`` are shared: :mod:`tests.support`."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any

from hypothesis import HealthCheck, settings

from sim.sitl import Flavour, FleetConfig
from tests.support.sitl_client import Client

Connect = Callable[..., Awaitable[Client]]
"""The ``connect`` fixture: ``await connect(fleet, link=0)``, a client that heard a HEARTBEAT."""


UNDER_LOAD = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
"""Hypothesis settings for a busy machine: no per-example deadline, no "generation too slow"
check (both measure wall time, which a loaded CPU stretches; neither is what is tested)."""


def one_vehicle(flavour: Flavour = Flavour.PX4, **fields: Any) -> FleetConfig:
    """One ideal vehicle of ``flavour`` on free ports at 4x real time, the SITL tests' usual
    fleet; ``fields`` are other :class:`FleetConfig` fields (or override these)."""
    usual: dict[str, Any] = {"ideal": True, "n": 1, "base_port": 0, "gcs_base_port": 0}
    return FleetConfig(**(usual | {"flavour": flavour, "speedup": 4.0} | fields))
