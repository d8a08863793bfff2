"""The observer at coarse control rates: its boundary layer widens with the step, so an
explicit super-twisting step does not ring (it drove commands to 2x max_accel at 5 Hz)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shared.control.smdo import SuperTwistingObserver
from shared.show.load import parse_show
from sim.rehearsal import RehearsalConfig, rehearse

SHOW = parse_show(Path("shows/default.json").read_text())


@pytest.mark.parametrize("rate", [5.0, 10.0])
def test_coarse_rates_keep_the_commands_smooth(rate: float) -> None:
    r = rehearse(
        SHOW,
        RehearsalConfig(rate=rate, wind="steady=5@270", tau_spread=0.3, record=False),
    ).report.to_json()
    assert r["max_accel_mps2"] <= SHOW.limits.max_accel
    assert r["command_tv_mps"] < 200.0  # 537 at 10 Hz and 761 at 5 Hz with a fixed layer
    assert r["tracking_error_m"]["rms"] < 0.10


def test_the_layer_is_the_configured_one_at_the_default_rate() -> None:
    obs = SuperTwistingObserver(1, np.array([1.06, 4.24]), np.array([0.55, 8.8]), boundary=0.05)
    assert obs._layer(0.02).tolist() == [0.05, 0.05]  # 50 Hz: (1.5 λ1 dt)² is below δ
    wide = obs._layer(0.1)  # 10 Hz: the velocity channel's slope 1.5 λ1/√δ is held to 1/dt
    assert wide[0] == 0.05
    assert wide[1] == pytest.approx((1.5 * 4.24 * 0.1) ** 2)
