"""Which messages a vehicle streams on one link, and when each is next due.

:class:`StreamSchedule` holds one link's message intervals (SET_MESSAGE_INTERVAL,
REQUEST_DATA_STREAM) in simulated seconds; the message ids are :mod:`sim.sitl.telemetry`'s.
"""

from __future__ import annotations

import math

from sim.sitl.telemetry import (
    ATTITUDE,
    BATTERY_STATUS,
    EKF_STATUS_REPORT,
    ESTIMATOR_STATUS,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    GPS_RAW_INT,
    HEARTBEAT,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    NAMED_VALUE_INT,
    SYS_STATUS,
    SYSTEM_TIME,
    VFR_HUD,
)

__all__ = ["DATA_STREAMS", "DEFAULT_RATES_HZ", "MAX_STREAM_HZ", "STREAMABLE", "StreamSchedule"]

DEFAULT_RATES_HZ: dict[int, float] = {
    HEARTBEAT: 1.0,
    SYS_STATUS: 1.0,
    SYSTEM_TIME: 1.0,
    GPS_RAW_INT: 2.0,
    ATTITUDE: 10.0,
    LOCAL_POSITION_NED: 10.0,
    GLOBAL_POSITION_INT: 10.0,
    BATTERY_STATUS: 1.0,
    EXTENDED_SYS_STATE: 1.0,
    HOME_POSITION: 0.5,
    NAMED_VALUE_INT: 1.0,
}
STREAMABLE = frozenset((*DEFAULT_RATES_HZ, VFR_HUD, EKF_STATUS_REPORT, ESTIMATOR_STATUS))

# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM) as ArduCopter fills them with the messages
# this SITL sends (measured on ArduCopter; the SITL's LED report rides with EXTRA3).
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    2: (SYS_STATUS, GPS_RAW_INT, EXTENDED_SYS_STATE),  # EXTENDED_STATUS
    6: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),  # POSITION
    10: (ATTITUDE,),  # EXTRA1
    11: (VFR_HUD,),  # EXTRA2
    12: (SYSTEM_TIME, EKF_STATUS_REPORT, BATTERY_STATUS, NAMED_VALUE_INT),  # EXTRA3
}
DATA_STREAMS[0] = tuple(m for group in DATA_STREAMS.values() for m in group)  # ALL

MAX_STREAM_HZ = 50.0
"""The fastest the SITL sends a stream [Hz]: the fleet sub-ticks at least this often
(``sim.sitl.fleet``); a faster SET_MESSAGE_INTERVAL is accepted and capped to it."""

_DUE_SLACK = 1e-6
"""A stream due within this much of ``now`` [s] is sent now: sub-tick and stream times are
float sums of the same period, so "due at 0.06" must not wait for the next sub-tick."""


class StreamSchedule:
    """Message intervals for one link and when each is next due (simulated seconds)."""

    def __init__(
        self,
        rates_hz: dict[int, float] | None = None,
        rate_scale: float = 1.0,
        phase: float = 0.0,
        max_hz: float = MAX_STREAM_HZ,
    ) -> None:
        """``phase`` (0..1) staggers the first send of each stream by that part of its interval,
        so that a fleet's 1 Hz messages do not all fall on the same tick. ``max_hz`` is the
        fastest the caller calls :meth:`due` [Hz]: no interval is kept shorter than its period,
        so :meth:`interval` (GET_MESSAGE_INTERVAL) is the interval actually delivered."""
        self._phase = phase % 1.0
        self._min_interval = 1.0 / max_hz
        base = DEFAULT_RATES_HZ if rates_hz is None else rates_hz
        self._default = {
            k: (self._cap(1.0 / (v * rate_scale)) if v > 0 else 0.0) for k, v in base.items()
        }
        self._interval = dict(self._default)
        self._next: dict[int, float] = {}
        self._soonest = -math.inf  # no stream is due before this time
        self._soonest_fast = -math.inf  # nor one faster than the tick (sub-ticks)

    def _cap(self, interval: float) -> float:
        # ArduPilot (GCS_MAVLINK::set_ap_message_interval) caps a stream at 80 % of its loop
        # rate, accepts the request and reports the capped interval; so does this schedule.
        return max(interval, self._min_interval)

    def interval(self, msg_id: int) -> float:
        """Current interval [s] (never shorter than ``1 / max_hz``); 0 when the stream is off."""
        return self._interval.get(msg_id, 0.0)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, > 0 interval in µs (capped at
        ``max_hz``: 10 000 µs asked with ``max_hz`` 50 keeps 20 000 µs)."""
        if msg_id not in STREAMABLE:
            return False
        if interval_us < 0:
            self._interval[msg_id] = 0.0
        elif interval_us == 0:
            self._interval[msg_id] = self._default.get(msg_id, 0.0)
        else:
            self._interval[msg_id] = self._cap(interval_us * 1e-6)
        self._next.pop(msg_id, None)
        self._soonest = self._soonest_fast = -math.inf
        return True

    def request_stream(self, stream_id: int, rate_hz: float, start: bool) -> bool:
        """REQUEST_DATA_STREAM as ArduPilot takes it: every message of the group
        (``DATA_STREAMS``) at ``rate_hz``; a stop or a rate of 0 turns the group off.
        False for a group this SITL has no message of."""
        group = DATA_STREAMS.get(stream_id)
        if group is None:
            return False
        on = start and rate_hz > 0
        for mid in group:
            self.set_interval(mid, 1e6 / rate_hz if on else -1.0)
        return True

    def due(self, now: float, faster_than: float = 0.0) -> list[int]:
        """Message ids due at ``now``; advances their next-due times.

        ``faster_than`` > 0 [s] (a telemetry sub-tick between two ticks of that length):
        only streams with a shorter interval are sent; the others stay due for the tick,
        so streams no faster than the tick keep the tick's timing (and share its snapshot).
        """
        late = now + _DUE_SLACK  # due up to this: due now
        if late < (self._soonest_fast if faster_than else self._soonest):
            return []
        out: list[int] = []
        nxt = self._next
        soonest = soonest_fast = math.inf
        # Called for every link at every sub-tick: plain comparisons, no min() calls.
        for mid, iv in self._interval.items():
            if iv <= 0.0:
                continue
            t = nxt.get(mid)
            if t is None:
                # Each stream gets its own offset (golden-ratio spread over message ids).
                t = nxt[mid] = (
                    now + ((self._phase + 0.618 * mid) % 1.0) * iv if self._phase else now
                )
            fast = iv < faster_than
            if t <= late and (fast or not faster_than):
                out.append(mid)
                # Keep the phase but never fall behind by more than one period.
                t = nxt[mid] = now + iv if now - t > iv else t + iv
            if t < soonest:
                soonest = t
            if fast and t < soonest_fast:
                soonest_fast = t
        self._soonest = soonest
        if faster_than:
            self._soonest_fast = soonest_fast
        return out
