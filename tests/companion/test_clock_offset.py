"""Clock offset from SYSTEM_TIME: delayed samples never read as a clock step."""

from __future__ import annotations

import pytest

from companion.autopilot import Telemetry


def test_minimum_filter_rejects_late_samples() -> None:
    t = Telemetry()
    assert t.clock_offset() is None
    true_offset = 0.012  # local clock 12 ms ahead of the autopilot's
    delays = [0.001, 0.150, 0.003, 0.090, 0.002]  # link + scheduling latency per sample
    for k, d in enumerate(delays):
        fc = 1.7e9 + k
        t.record_fc_time(fc, fc + true_offset + d)
    assert t.clock_offset() == pytest.approx(true_offset + 0.001)


def test_window_follows_a_real_step() -> None:
    t = Telemetry()
    for k in range(8):
        t.record_fc_time(1.7e9 + k, 1.7e9 + k + 0.010)
    for k in range(8, 16):
        t.record_fc_time(1.7e9 + k, 1.7e9 + k + 0.200)  # the local clock really jumped
    assert t.clock_offset() == pytest.approx(0.200)
