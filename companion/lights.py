"""The show's LED colour for this drone, sent only when it changes.

Pure (no I/O): the agent asks :class:`LightCue` each tick for the colour due
at show time t and sends it to the autopilot (LED_CONTROL, see
``Autopilot.set_led``) only when it differs from what was last sent, or as a
periodic refresh so that a vehicle that missed a message catches up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.show.evaluate import CompiledShow

__all__ = ["RGB", "LightCue"]

RGB = tuple[int, int, int]


@dataclass
class LightCue:
    """Colour changes for row ``row`` of ``cs`` (0–255 per channel)."""

    cs: CompiledShow
    row: int = 0
    refresh_s: float = 2.0  # resend an unchanged colour this often (lost datagrams)
    min_interval_s: float = 0.05  # at most 20 changes a second on the FC link
    _last: RGB | None = None
    _last_sent_at: float = -1e18
    # Show times [from, until] over which the colour is known to stay ``_last``: inside
    # it a tick evaluates nothing (most of a show holds its colours between fades).
    _steady: tuple[float, float] = (math.inf, -math.inf)

    @property
    def last(self) -> RGB | None:
        """The colour last handed out for sending (None before the first)."""
        return self._last

    def due(self, show_time: float, now: float) -> RGB | None:
        """The colour to send now, or None when nothing needs sending."""
        since = now - self._last_sent_at
        if since < self.min_interval_s:
            return None  # nothing may be sent yet, so nothing needs evaluating
        t = min(max(show_time, 0.0), self.cs.duration)
        lo, hi = self._steady
        if lo <= t <= hi and since < self.refresh_s and self._last is not None:
            return None  # still the colour last sent
        c = self.cs.colors(t)[self.row]
        rgb: RGB = (int(c[0]), int(c[1]), int(c[2]))
        self._steady = (t, self.cs.colors_steady_until(t))
        if rgb != self._last or since >= self.refresh_s:
            self._last = rgb
            self._last_sent_at = now
            return rgb
        return None
