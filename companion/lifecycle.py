"""The show lifecycle as an explicit, sans-io state machine; every transition is logged.

idle → loaded → preflight → armed → takeoff → show → landing → landed, with hold,
land and rtl reachable on command or failsafe from any flying state. The machine
takes events and times in; it never touches the network or a clock.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Event", "Lifecycle", "Phase", "Transition"]

log = logging.getLogger("skyform.agent")


class Phase(enum.StrEnum):
    IDLE = "idle"
    LOADED = "loaded"
    PREFLIGHT = "preflight"
    ARMED = "armed"
    TAKEOFF = "takeoff"
    SHOW = "show"
    HOLD = "hold"
    LANDING = "landing"
    RTL = "rtl"
    LANDED = "landed"


class Event(enum.StrEnum):
    LOAD = "load"
    START = "start"
    PREFLIGHT_OK = "preflight ok"
    PREFLIGHT_FAILED = "preflight failed"
    ARMED = "armed"
    AT_START = "at start"  # airborne at the show's start position (or t = 0 reached)
    SHOW_END = "show end"
    HOLD = "hold"
    LAND = "land"
    RTL = "rtl"
    RESUME = "resume"
    TOUCHDOWN = "touchdown"
    ABORT = "abort"
    DISARMED = "disarmed"  # the vehicle disarmed under the agent (not a landing it flew)


P, E = Phase, Event
FLYING = (P.ARMED, P.TAKEOFF, P.SHOW, P.HOLD, P.LANDING, P.RTL)
_TABLE: dict[tuple[Phase, Event], Phase] = {
    (P.IDLE, E.LOAD): P.LOADED,
    (P.LOADED, E.LOAD): P.LOADED,
    (P.LANDED, E.LOAD): P.LOADED,
    (P.LOADED, E.START): P.PREFLIGHT,
    (P.PREFLIGHT, E.PREFLIGHT_OK): P.PREFLIGHT,
    (P.PREFLIGHT, E.PREFLIGHT_FAILED): P.LOADED,
    (P.PREFLIGHT, E.ABORT): P.LOADED,
    (P.PREFLIGHT, E.ARMED): P.ARMED,
    (P.ARMED, E.AT_START): P.TAKEOFF,
    (P.TAKEOFF, E.AT_START): P.SHOW,
    (P.SHOW, E.SHOW_END): P.LANDING,
    (P.HOLD, E.RESUME): P.SHOW,
    (P.LANDING, E.TOUCHDOWN): P.LANDED,
    (P.RTL, E.TOUCHDOWN): P.LANDED,
    (P.HOLD, E.TOUCHDOWN): P.LANDED,
    # Auto-disarm, a crash, a kill switch: nothing left to command (the later phases wait
    # for touchdown, and send no setpoints meanwhile).
    (P.ARMED, E.DISARMED): P.LANDED,
    (P.TAKEOFF, E.DISARMED): P.LANDED,
    (P.SHOW, E.DISARMED): P.LANDED,
}
for _p in FLYING:
    _TABLE.setdefault((_p, E.HOLD), P.HOLD)
    _TABLE.setdefault((_p, E.LAND), P.LANDING)
    _TABLE.setdefault((_p, E.ABORT), P.LANDING)
    _TABLE.setdefault((_p, E.RTL), P.RTL)
_TABLE[(P.LANDING, E.HOLD)] = P.HOLD


@dataclass(frozen=True)
class Transition:
    t: float  # s, the caller's clock
    old: Phase
    new: Phase
    event: Event
    reason: str


class Lifecycle:
    """Current phase plus the history of transitions; ``fire`` returns the new phase or None."""

    def __init__(self, on_transition: Callable[[Transition], None] | None = None) -> None:
        self.phase = Phase.IDLE
        self.history: list[Transition] = []
        self._on = on_transition

    def allowed(self, event: Event) -> bool:
        return (self.phase, event) in _TABLE

    def fire(self, event: Event, t: float, reason: str = "") -> Phase | None:
        new = _TABLE.get((self.phase, event))
        if new is None:
            log.debug("ignored %s in %s (%s)", event, self.phase, reason)
            return None
        tr = Transition(t, self.phase, new, event, reason)
        self.history.append(tr)
        log.info("phase %s -> %s on %s%s", tr.old, tr.new, event, f" ({reason})" if reason else "")
        self.phase = new
        if self._on is not None:
            self._on(tr)
        return new

    @property
    def flying(self) -> bool:
        return self.phase in FLYING
