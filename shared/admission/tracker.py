"""Worst-case bookkeeping for one rule over many (time, drone) samples."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from shared.admission.findings import Finding, Severity
from shared.frames import F64

__all__ = ["Worst"]

_MAX_DRONES_LISTED = 20


@dataclass
class Worst:
    """Tracks where ``value`` breaches ``limit`` (above it, or below when ``below``)."""

    rule: str
    limit: float
    severity: Severity
    below: bool = False
    count: int = 0
    value: float = float("nan")
    t: float = float("nan")
    drone: int = -1
    drones: set[int] = field(default_factory=set)

    def update(self, ts: F64, values: F64) -> None:
        """Fold in ``values`` shaped (T, N) sampled at times ``ts`` (T,)."""
        if values.size == 0:
            return
        # One fast reduction first: most samples of most shows breach nothing.
        m = values.min() if self.below else values.max()
        if m != m:  # NaN (a degenerate show): unknown counts as a breach, never as fine
            values = np.nan_to_num(values, nan=-np.inf if self.below else np.inf)
        elif (not m < self.limit) if self.below else (not m > self.limit):
            return
        bad: NDArray[np.bool_] = values < self.limit if self.below else values > self.limit
        n_bad = int(bad.sum())
        if not n_bad:
            return
        self.count += n_bad
        if len(self.drones) < _MAX_DRONES_LISTED:
            cols = np.flatnonzero(bad.any(axis=0)) + 1
            self.drones.update(int(c) for c in cols[: _MAX_DRONES_LISTED - len(self.drones)])
        masked = np.where(bad, values, np.inf if self.below else -np.inf)
        k = int(np.argmin(masked) if self.below else np.argmax(masked))
        ti, di = np.unravel_index(k, values.shape)
        v = float(values[ti, di])
        worse = v < self.value if self.below else v > self.value
        if self.drone < 0 or worse:
            self.value, self.t, self.drone = v, float(ts[ti]), int(di) + 1

    def finding(
        self,
        what: str,
        unit: str,
        limit_name: str,
        *,
        measured: Callable[[float], str] | None = None,
    ) -> Finding | None:
        """The finding for this rule, or None when nothing breached.

        The message reads ``drone K {what} {value} {unit} at t = …, above/below
        {limit_name} = {limit} {unit}``; ``measured`` (value → text) replaces
        ``{what} {value} {unit}``, and then ``limit_name`` is the whole comparison.
        """
        if not self.count:
            return None
        drones = sorted({self.drone, *self.drones})
        more = "+" if len(drones) >= _MAX_DRONES_LISTED else ""  # the list stops there
        over = f"{len(drones)}{more} drone{'' if len(drones) == 1 and not more else 's'}"
        others = f"; {self.count} samples over {over}" if self.count > 1 else ""
        if measured is None:
            cmp = "below" if self.below else "above"
            head = f"{what} {self.value:.3g} {unit}"
            against = f"{cmp} {limit_name} = {self.limit:.3g} {unit}"
        else:
            head, against = measured(self.value), limit_name
        msg = f"drone {self.drone} {head} at t = {self.t:.2f} s, {against}{others}"
        return Finding(
            severity=self.severity,
            rule=self.rule,
            message=msg,
            drones=drones,
            t=round(self.t, 3),
            value=round(self.value, 4),
            limit=round(self.limit, 4),
            count=self.count,
        )
