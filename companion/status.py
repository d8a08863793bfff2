"""What the agent reports: its status to the ground, refused packets and its run summary."""

from __future__ import annotations

import logging
import math

from companion.autopilot import Autopilot
from companion.control_log import LoopStats
from companion.core import AgentCore
from companion.ground_link import AgentStatus
from companion.neighbours import NeighbourLink
from companion.preflight import clock_lag_allowed
from companion.show_slot import LoadedShow

__all__ = ["REJECTED_LOG_S", "RejectedLog", "agent_status", "log_run_summary"]

log = logging.getLogger("skyform.agent")
REJECTED_LOG_S = 10.0  # at most one "neighbour packets rejected" line per this [s]


def agent_status(
    core: AgentCore,
    fc: Autopilot,
    nlink: NeighbourLink | None,
    loop_stats: LoopStats,
    now: float,
    show_clock: float,
    *,
    readiness: str,
    limits: dict[str, float],
    preflight: str | None,
) -> AgentStatus:
    """The status at monotonic ``now`` [s] and ``show_clock`` (UTC [s], the show's clock).

    ``readiness``: what the start waits for (""); ``limits``: the autopilot's limits read
    at pre-flight, SI; ``preflight``: the pre-flight's problem ("" none) while a show is
    loaded and not started, None elsewhere (the question does not arise)."""
    tel = fc.telemetry
    show = core.show
    st = core.own_state(tel)
    alive = sum(show.table.alive(now)) if show is not None else 0
    extra: dict[str, object] = {"preflight_ok": False}
    if preflight is not None:
        extra = {"preflight_ok": not preflight, "preflight": preflight}
    if show is not None and nlink is not None:
        # link_quality: 0..1, the fraction of the packets the neighbours sent that arrived
        # over the last few seconds (absent before any was heard); neighbour_rejected:
        # packets refused so far, per reason.
        q = nlink.link_quality(now)
        if q is not None:
            extra["link_quality"] = q
        extra["neighbour_rejected"] = dict(show.table.rejected)
    if readiness:
        extra["readiness"] = readiness
    if limits:
        extra["autopilot_limits"] = dict(limits)
    extra["clock_lag_allowed_ms"] = clock_lag_allowed(fc.flavour) * 1000.0
    return AgentStatus(
        sysid=core.cfg.sysid,
        slot=show.slot if show else None,
        phase=str(core.life.phase),
        show_time=core.show_time(show_clock),
        pos=tuple(float(x) for x in st[0]) if st else None,  # type: ignore[arg-type]
        vel=tuple(float(x) for x in st[1]) if st else None,  # type: ignore[arg-type]
        battery=tel.battery,
        armed=tel.armed,
        fc_link=fc.link_ok(),
        clock_offset_s=tel.clock_offset(),
        neighbours_alive=alive,
        failsafe=core.failsafe,
        loop_jitter_p99_ms=loop_stats.p99_ms(),
        led=tel.led_rgb if tel.led_rgb is not None else _led_sent(show),
        geo=tel.geodetic(),
        extra=extra,
    )


def _led_sent(show: LoadedShow | None) -> tuple[int, int, int] | None:
    """The LED colour last commanded (the vehicle's own report is preferred)."""
    lights = show.lights if show is not None else None
    return lights.last if lights is not None else None


class RejectedLog:
    """One warning line for the neighbour packets refused since the last, at most every
    ``REJECTED_LOG_S``."""

    def __init__(self) -> None:
        self._logged: dict[str, int] = {}
        self._at = -math.inf  # monotonic s of the last line

    def log(self, rejected: dict[str, int], now: float) -> None:
        """``rejected``: the counts so far per reason; ``now``: monotonic [s]."""
        if now - self._at < REJECTED_LOG_S or rejected == self._logged:
            return
        new = {k: d for k, n in rejected.items() if (d := n - self._logged.get(k, 0)) > 0}
        self._logged = dict(rejected)
        if new:  # (a new show's table starts its counts afresh)
            log.warning("neighbour packets rejected: %s", _counts(new))
            self._at = now


def log_run_summary(
    loop_stats: LoopStats, show: LoadedShow | None, nlink: NeighbourLink | None
) -> None:
    """The control loop's timing and the neighbour packets refused, once at the end."""
    loop = loop_stats.summary()
    if loop:
        log.info(
            "control loop: jitter p50 %.2f ms, p99 %.2f ms; CPU per tick p50 %.2f ms,"
            " p99 %.2f ms; %d skips over %d deadlines",
            loop["jitter_p50_ms"], loop["jitter_p99_ms"], loop["cpu_p50_ms"],
            loop["cpu_p99_ms"], loop["skipped"], loop["skipped_ticks"],
        )  # fmt: skip
    if show is not None and nlink is not None:
        rej = dict(show.table.rejected)
        log.info(
            "neighbour packets: %d accepted, rejected %s",
            nlink.accepted,
            _counts(rej) if rej else "none",
        )


def _counts(by_reason: dict[str, int]) -> str:
    """``{"tag": 3, "another run": 1}`` → ``"3 tag, 1 another run"``."""
    return ", ".join(f"{n} {why}" for why, n in sorted(by_reason.items()))
