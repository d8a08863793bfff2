"""Own position samples as the law consumes them: each once, at its own time.

:class:`SampleTimes` gives the time a sample integrates over (None: seen already);
:class:`OwnEstimate` fuses each sample at its own time and carries it to the loop's.
Pure: the caller passes the telemetry and the time.
"""

from __future__ import annotations

import numpy as np

from companion.autopilot import Telemetry
from shared.control.estimator import Estimator, EstimatorParams

__all__ = ["OwnEstimate", "SampleTimes"]


class SampleTimes:
    """Which position sample the controller used last, and when it was taken."""

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate  # the control period [s]
        self.seen_seq = 0  # the last position sample the controller used
        self._stamp: float | None = None
        self._time = 0.0

    def dt(self, tel: Telemetry, dt_loop: float) -> float | None:
        """The time [s] the controller integrates over, or None when it has seen this
        sample.

        The observers must see each position sample once, with its own time: the
        autopilot streams at its own rate (a 25 Hz SITL under a 50 Hz loop), and a
        repeated sample fed as new reads as a stop followed by a jump. Back ends that
        do not count samples (``pos_seq`` 0) step every tick with the loop's dt."""
        seq = tel.pos_seq
        if seq == 0:
            return dt_loop
        if seq == self.seen_seq:
            return None
        stamp, prev = tel.pos_stamp, self._stamp
        first = self.seen_seq == 0
        prev_time = self._time
        self.seen_seq, self._stamp, self._time = seq, stamp, tel.pos_time
        period = self.period
        if first:
            return period
        d = stamp - prev if stamp is not None and prev is not None else -1.0
        if d <= 0.0:  # no sample times, or the autopilot rebooted: the arrival times
            d = tel.pos_time - prev_time
        return min(max(d, 0.001), 5 * period)


class OwnEstimate:
    """This drone's (position, velocity) estimate (shared.control.estimator, the
    rehearsal's), made afresh for each flight (:meth:`reset`)."""

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self._est: Estimator | None = None
        self._seq = 0  # the last position sample fused
        self._raw: tuple[object, object] = (None, None)  # and its (NED pos, vel)

    def reset(self) -> None:
        self._est = None

    def carry(
        self, st: tuple[np.ndarray, np.ndarray], tel: Telemetry, now: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Own (position, velocity) (3,) carried to ``now`` (monotonic s), each new sample
        ``st`` fused at its own time: its arrival less its own latency (its time_boot_ms
        placed by TIMESYNC), else less the median latency (0 before one is known). A
        sample repeated unchanged (a fix held between two, re-sent at the stream's rate)
        is no new measurement."""
        est = self._est
        age = tel.sample_age()
        if age is None:
            age = tel.position_latency() or 0.0
        t_s = tel.pos_time - age
        pos, vel = st[0].reshape(1, 3), st[1].reshape(1, 3)
        raw = (tel.pos_ned, tel.vel_ned)
        if est is None:
            est = self._est = Estimator(1, self.params)
            est.reset(pos, vel, t_s)
        elif (tel.pos_seq != self._seq or not tel.pos_seq) and raw != self._raw:
            t_s = max(t_s, est.t)  # a latency estimate that moved is no step back in time
            est.propagate(vel, t_s)
            est.fuse(pos, t_s)
        self._seq, self._raw = tel.pos_seq, raw
        p, v = est.predict(max(now, est.t))
        return p[0], v[0]
