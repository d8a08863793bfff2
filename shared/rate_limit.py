"""A token bucket (sans-io: the caller passes the time)."""

from __future__ import annotations

__all__ = ["TokenBucket"]


class TokenBucket:
    """At most ``rate_hz`` events a second on average, ``burst`` at once.

    ``take(now)`` spends one token when there is one (True) and refuses otherwise
    (False); ``now`` is any monotonic clock [s]. The bucket starts full."""

    def __init__(self, rate_hz: float, burst: float) -> None:
        if not (rate_hz > 0.0 and burst >= 1.0):
            raise ValueError(f"rate {rate_hz} Hz, burst {burst}: need rate > 0 and burst >= 1")
        self.rate_hz = rate_hz
        self.burst = burst
        self._tokens = burst
        self._at: float | None = None
        self.refused = 0

    def take(self, now: float) -> bool:
        if self._at is not None and now > self._at:
            self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate_hz)
        if self._at is None or now > self._at:
            self._at = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.refused += 1
        return False
