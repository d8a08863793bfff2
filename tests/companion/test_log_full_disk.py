"""A log that cannot be written (a full SD card) must not stop the agent flying."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.autopilot import parse_fc_url
from companion.control_log import ControlLog
from companion.pymavlink_fc import PymavlinkAutopilot
from companion.tlog import TlogWriter

FULL = Path("/dev/full")  # every write: ENOSPC
pytestmark = pytest.mark.skipif(not FULL.exists(), reason="needs /dev/full")


def test_setpoints_go_on_when_the_tlog_disk_is_full() -> None:
    # Every setpoint is written to the .tlog first: ENOSPC raised out of send_velocity
    # (into the control tick, which ended the agent in flight).
    tlog = TlogWriter(FULL)
    fc = PymavlinkAutopilot(parse_fc_url("udpout://127.0.0.1:9"), 1, tlog=tlog)
    for _ in range(20_000):  # ~1.2 MB: far past the write buffer
        fc.send_velocity((1.0, 0.0, 0.0), 0.0)
    assert fc.sent == 20_000
    tlog.close()
    tlog.close()


def test_the_control_log_on_a_full_disk_neither_raises_nor_fails_to_close() -> None:
    log = ControlLog(FULL)
    z = np.zeros(3)
    for i in range(5_000):  # ~0.5 MB of rows
        log.row(i * 0.02, "show", z, z, 2, np.zeros(6), z, 0.001)
    log.close()
    log.close()
