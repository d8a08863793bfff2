"""The fleet registry's start check against the clocks its agents report: the offset bound
the GCS applies widened by the lag each agent allows (no broker, no sockets)."""

from __future__ import annotations

import pytest

from gcs.fleet import FleetRegistry
from shared.fleet_protocol import Telemetry


@pytest.mark.parametrize(
    ("offset_ms", "lag_ms", "ready"),
    [
        (189.0, 250.0, True),  # ArduPilot's GNSS time, as the agent allows it
        (189.0, None, False),  # the same offset from an agent that allows no lag
        (320.0, 250.0, False),  # beyond the bound and the lag together
        (-60.0, 250.0, False),  # the lag allowance is one-sided: a clock ahead is wrong
        (-20.0, None, True),
    ],
)
def test_the_start_allows_the_clock_lag_its_agent_allows(
    offset_ms: float, lag_ms: float | None, ready: bool
) -> None:
    """Real ArduCopters' UTC (GNSS time) lags by ~190 ms, which each agent allows for: the
    GCS widens its ±50 ms bound by that allowance, on the lagging side only."""
    reg = FleetRegistry(now=lambda: 10.0)
    reg.telemetry(
        Telemetry(
            sysid=1,
            t=10.0,
            state="loaded",
            show_id="s",
            slot=1,
            preflight_ok=True,
            clock_offset_ms=offset_ms,
            clock_lag_allowed_ms=lag_ms,
        )
    )
    why = reg.not_ready([1], "s", 50.0)
    assert (why == {}) is ready, why
    if not ready:
        assert "clock offset" in why[1]
