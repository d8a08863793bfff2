"""Faults on demand: option parsing and the neighbour-packet loss filter.

``--loss P`` drops each received neighbour datagram with probability P (seeded);
``--kill-agent SYSID@T`` cancels that agent at show time T (its vehicle's setpoint
timeout holds and then lands it); ``--restart-gcs T`` stops the GCS (and the embedded
broker with it) at show time T and starts it again on the same port and database;
``--clock-offset SYSID=MS`` shifts that agent's system clock by MS milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from shared.errors import ConfigError

__all__ = [
    "Kill",
    "LossFilter",
    "check_fault_times",
    "check_one_per_sysid",
    "parse_clock_offset",
    "parse_kill",
]


@dataclass(frozen=True)
class Kill:
    sysid: int
    at_s: float  # show time [s]


def parse_kill(spec: str) -> Kill:
    """``SYSID@T``: stop agent SYSID at show time T seconds."""
    sysid, sep, t = spec.partition("@")
    try:
        k = Kill(int(sysid), float(t))
    except ValueError:
        k = Kill(0, math.nan)
    if not sep or k.sysid < 1 or not math.isfinite(k.at_s) or k.at_s < 0:
        raise ConfigError("bad --kill-agent", where=spec, why="expected SYSID@SECONDS, e.g. 3@20")
    return k


def check_fault_times(
    kills: tuple[Kill, ...], restart_gcs_s: float | None, duration_s: float
) -> None:
    """Every fault at a finite show time within the show (0 ≤ T < duration): one
    scheduled after the end, or at NaN/inf, would silently never happen."""
    why = f"show time 0 ≤ T < {duration_s:g} s, the show's length"
    for k in kills:
        if not (math.isfinite(k.at_s) and 0.0 <= k.at_s < duration_s):
            raise ConfigError(
                "fault outside the show", where=f"--kill-agent {k.sysid}@{k.at_s:g}", why=why
            )
    if restart_gcs_s is not None and not (
        math.isfinite(restart_gcs_s) and 0.0 <= restart_gcs_s < duration_s
    ):
        raise ConfigError(
            "fault outside the show", where=f"--restart-gcs {restart_gcs_s:g}", why=why
        )


def check_one_per_sysid(
    kills: tuple[Kill, ...], clock_offsets_ms: tuple[tuple[int, float], ...]
) -> None:
    """At most one --kill-agent and one --clock-offset per sysid: a second kill of an
    agent already stopped is no fault (it counted twice, and the GCS restart then
    waited for one vehicle too few), and of two offsets only the last was applied."""
    killed: dict[int, float] = {}
    for k in kills:
        if k.sysid in killed:
            raise ConfigError(
                "duplicate fault",
                where=f"--kill-agent {k.sysid}@{k.at_s:g}",
                why=f"agent {k.sysid} is already killed at {killed[k.sysid]:g} s; "
                "one --kill-agent per sysid",
            )
        killed[k.sysid] = k.at_s
    offset: dict[int, float] = {}
    for s, ms in clock_offsets_ms:
        if s in offset:
            raise ConfigError(
                "duplicate fault",
                where=f"--clock-offset {s}={ms:g}",
                why=f"agent {s} already runs {offset[s]:g} ms off; one --clock-offset per sysid",
            )
        offset[s] = ms


def parse_clock_offset(spec: str) -> tuple[int, float]:
    """``SYSID=MS``: that agent's clock runs MS milliseconds ahead (negative: behind)."""
    sysid, sep, ms = spec.partition("=")
    try:
        s, v = int(sysid), float(ms)
    except ValueError:
        s, v = 0, math.nan
    if not sep or s < 1 or not math.isfinite(v) or abs(v) > 600_000:
        raise ConfigError("bad --clock-offset", where=spec, why="expected SYSID=MILLISECONDS")
    return s, v


class LossFilter:
    """Wraps a datagram handler: drops each datagram with probability ``p`` (counted)."""

    def __init__(self, inner: Callable[[bytes], None], p: float, rng: np.random.Generator) -> None:
        self.inner = inner
        self.p = p
        self.rng = rng
        self.seen = 0
        self.dropped = 0

    def __call__(self, data: bytes) -> None:
        self.seen += 1
        if self.rng.random() < self.p:
            self.dropped += 1
            return
        self.inner(data)
