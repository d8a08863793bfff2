"""Deadline-miss accounting of the full-stack rehearsal (no processes: the counters alone)."""

from __future__ import annotations

import time

from sim.fullstack.agent_worker import CountingLoopStats
from sim.fullstack.collect import _by_second


def test_misses_count_late_and_skipped_ticks_in_flight_only() -> None:
    flying = [False]
    ls = CountingLoopStats(0.02, lambda: flying[0])
    ls.jitter(0.5)  # on the ground: neither a tick nor a miss
    flying[0] = True
    ls.jitter(0.001)
    ls.jitter(0.019)
    ls.jitter(0.020)  # one whole period late: missed
    ls.jitter(0.150)
    ls.skip(4)  # fell behind: each skipped deadline is a tick and a miss
    assert (ls.ticks, ls.missed) == (8, 6)
    assert sum(ls.miss_by_s.values()) == ls.missed
    assert len(ls.miss_at) == 2  # the first few, with their lateness
    assert ls.worst == 0.150


def test_every_miss_lands_in_its_show_second() -> None:
    now = int(time.time())
    start = now + 10.0  # the show starts 10 s after the first bin: take-off is negative
    agents = [
        {"miss_by_s": {str(now): 300, str(now + 12): 7}},  # JSON keys: strings
        {"miss_by_s": {now: 1}},
    ]
    assert _by_second(agents, start) == {"-10": 301, "2": 7}
    assert _by_second(agents, None) == {}
