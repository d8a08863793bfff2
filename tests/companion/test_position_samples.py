"""Position samples that are not numbers (an autopilot without an estimate sends NaN) are
dropped at the autopilot edge, on real MAVLink bytes, before any observer sees them."""

from __future__ import annotations

import math

from companion.autopilot import Telemetry, parse_fc_url
from companion.pymavlink_fc import PymavlinkAutopilot
from shared.mavlink_dialect import mav


def _lpn(x: float, vz: float, boot_ms: int) -> bytes:
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    return link.local_position_ned_encode(boot_ms, x, 0.0, -2.0, 0.0, 0.0, vz).pack(link)


def test_nan_and_inf_samples_are_counted_and_dropped() -> None:
    fc = PymavlinkAutopilot(parse_fc_url("udpout://127.0.0.1:9"), 1)
    fc.on_datagram(_lpn(1.0, 0.5, 100), ("127.0.0.1", 9))
    fc.on_datagram(_lpn(math.nan, 0.5, 120), ("127.0.0.1", 9))
    fc.on_datagram(_lpn(2.0, math.inf, 140), ("127.0.0.1", 9))
    t = fc.telemetry
    assert t.pos_ned == (1.0, 0.0, -2.0)  # the last finite sample stands
    assert t.vel_ned == (0.0, 0.0, 0.5)
    assert (t.pos_seq, t.bad_positions) == (1, 2)
    assert t.pos_stamp == 0.1
    fc.on_datagram(_lpn(3.0, 0.0, 160), ("127.0.0.1", 9))
    assert (t.pos_ned[0], t.pos_seq) == (3.0, 2)


def test_a_refused_sample_does_not_refresh_the_link() -> None:
    t = Telemetry()
    assert t.record_position((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), now=10.0)
    assert not t.record_position((math.nan, 0.0, -1.0), (0.0, 0.0, 0.0), now=11.0)
    assert t.pos_time == 10.0  # only finite samples keep the link alive
