"""The start sequence: wait for the autopilot, pre-flight, arm, take off before t = 0.

It runs in the agent's task group beside the command loop, so a hold, land, abort or
rtl, or a failsafe, may change the phase at any of its awaits: after each it carries
on only while the show it started is loaded and the phase is still the one it left.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable, Coroutine, Sequence
from typing import Protocol

from companion.actions import Action
from companion.agent_config import AgentConfig
from companion.autopilot import Autopilot
from companion.core import AgentCore
from companion.failsafes import stand_off_trip
from companion.ground_link import GroundLink
from companion.lifecycle import Event, Phase
from companion.limits import AutopilotLimits
from companion.preflight import (
    Inputs,
    clock_lag_allowed,
    missing_input,
    preflight_inputs,
    too_late,
)  # fmt: skip
from companion.preflight import not_ready as fc_not_ready

__all__ = ["StartHost", "clock_line", "start_sequence", "wait_ready"]

log = logging.getLogger("skyform.agent")


class StartHost(Protocol):
    """What the start sequence needs of the runner that hosts it."""

    core: AgentCore
    cfg: AgentConfig
    fc: Autopilot
    ground: GroundLink
    limits: AutopilotLimits
    readiness: str

    def mono(self) -> float: ...
    def inputs(self) -> Inputs: ...
    def spawn(self, coro: Coroutine[object, object, object], name: str) -> None: ...
    async def check_limits(self) -> None: ...
    async def restore_params(self) -> None: ...
    async def perform(self, actions: Sequence[Action]) -> None: ...
    def start_refused(self, why: str) -> None: ...
    def log_clock(self, when: str) -> None: ...
    def design_law(self) -> None: ...


async def start_sequence(host: StartHost, command_id: str) -> None:
    """Pre-flight, arm and take off to the show's start position before t = 0 (a
    cancelled start that had already armed is landed, which disarms on the ground)."""
    core, cfg, fc = host.core, host.cfg, host.fc
    now = host.mono
    show = core.show
    assert show is not None

    def still(phase: Phase) -> bool:
        return core.show is show and core.life.phase is phase and show.start_utc is not None

    async def refuse(why: str) -> None:
        await host.ground.ack(command_id, False, why)
        host.start_refused(why)

    if cfg.autopilot_limits == "warn":  # read beside the wait: never delays the start
        host.spawn(_limits_when_heard(host), "limits")
    await wait_ready(host)
    if cfg.autopilot_limits != "warn" and still(Phase.PREFLIGHT):
        await host.check_limits()
    # On the ground until arm_lead_s before t = 0: a start far ahead is not spent
    # hovering on the battery.
    while still(Phase.PREFLIGHT):
        ts = core.show_time(host.inputs().show_clock)
        if ts is None or ts >= -cfg.arm_lead_s:
            break
        await asyncio.sleep(min(0.1, -cfg.arm_lead_s - ts))
    if not still(Phase.PREFLIGHT):
        return
    problem = core.preflight_problem(host.inputs())
    if problem:
        show.start_utc = None
        core.life.fire(Event.PREFLIGHT_FAILED, now(), problem)
        if host.limits.restore and not cfg.exit_when_landed:  # (standalone: at the end)
            host.spawn(host.restore_params(), "restore-params")
        core.stats.failsafes.append(f"preflight: {problem}")
        await refuse(f"pre-flight failed: {problem}")
        return
    core.life.fire(Event.PREFLIGHT_OK, now(), "checks passed")
    host.log_clock("pre-flight")
    host.design_law()
    armed = await fc.arm()
    if not still(Phase.PREFLIGHT):
        if armed:
            log.warning("start cancelled while arming: landing (disarms on the ground)")
            await fc.land()
        return
    if not armed:
        show.start_utc = None
        core.life.fire(Event.PREFLIGHT_FAILED, now(), "arming refused")
        await refuse("arming refused")
        return
    # The last moment on the ground: an arm that took long (its retries, ArduPilot's
    # mode change first) may end past the grace the checks above saw met.
    late = too_late(core.show_time(host.inputs().show_clock), cfg.late_start_s)
    if late:
        show.start_utc = None
        core.life.fire(Event.PREFLIGHT_FAILED, now(), late)
        core.stats.failsafes.append(f"start too late: {late}")
        log.warning("armed too late: landing (disarms on the ground)")
        await fc.land()
        await refuse(f"start too late: {late}")
        return
    core.armed(now())
    await _take_off(host, still)


async def _take_off(host: StartHost, still: Callable[[Phase], bool]) -> None:
    core, cfg, fc = host.core, host.cfg, host.fc
    now = host.mono
    ref0 = core.reference(0.0).pos[0]
    alt = float(max(ref0[2], cfg.air_floor_m))
    if not await fc.takeoff(alt):
        if still(Phase.ARMED):
            await host.perform(core.land("takeoff refused", now()))
        return
    # A pilot's stick mode once the takeoff has shown (a pad left in position mode
    # reads "manual" until the autopilot's takeoff mode shows): a pilot took over.
    auto_seen = False

    def piloted() -> bool:
        nonlocal auto_seen
        mode = fc.telemetry.mode
        auto_seen = auto_seen or mode in ("takeoff", "guided", "hold")
        return auto_seen and mode == "manual"

    try:
        async with asyncio.timeout(cfg.takeoff_timeout_s):
            while still(Phase.ARMED) and not piloted():
                st = core.own_state(fc.telemetry)
                if st is not None and st[0][2] >= alt - 0.3:
                    break
                await asyncio.sleep(0.05)
    except TimeoutError:
        if fc.telemetry.mode != "manual":
            await host.perform(core.land("takeoff timeout", now()))
            return
    if still(Phase.ARMED) and (piloted() or fc.telemetry.mode == "manual"):
        core.stand_off(stand_off_trip(core.life.phase), now())
        return
    if not still(Phase.ARMED):
        return  # landed, held or sent home meanwhile: that command flies it now
    core.airborne(alt, now())


async def wait_ready(host: StartHost) -> None:
    """Wait (at most ``connect_timeout_s``) for the autopilot's heartbeat, its estimate
    (:func:`companion.preflight.not_ready`) and the pre-flight's inputs, saying what it
    waits for in the log every 5 s and in the status (``readiness``). At the deadline
    the pre-flight checks name what is missing."""
    t0 = host.mono()
    said = t0 - 3.0  # the first line after 2 s of waiting, then every 5 s
    cfg = host.cfg
    try:
        async with asyncio.timeout(cfg.connect_timeout_s):
            while True:
                inp = host.inputs()
                why = fc_not_ready(inp.fc, inp.now)
                if not why and preflight_inputs(inp.fc.tel, cfg):
                    break
                why = why or missing_input(inp.fc.tel)
                now = host.mono()
                host.readiness = f"waiting for the autopilot's {why}, {now - t0:.0f} s"
                if now - said >= 5.0:
                    said = now
                    log.info("%s", host.readiness)
                await asyncio.sleep(0.05)
    except TimeoutError:
        pass
    inp = host.inputs()
    if host.mono() - t0 >= 1.0 and not fc_not_ready(inp.fc, inp.now):
        log.info("autopilot ready after %.1f s", host.mono() - t0)
    host.readiness = ""


async def _limits_when_heard(host: StartHost) -> None:
    """The limits check once the autopilot is heard (at most ``connect_timeout_s``)."""
    with contextlib.suppress(TimeoutError):
        async with asyncio.timeout(host.cfg.connect_timeout_s):
            while not host.fc.link_ok():  # noqa: ASYNC110  # telemetry poll
                await asyncio.sleep(0.1)
            await host.check_limits()


def clock_line(fc: Autopilot, cfg: AgentConfig) -> str:
    """The clock offset, its uncertainty, where it comes from and the bound it is held to."""
    est = fc.telemetry.clock_estimate()
    if est is None:
        value = "unknown"
    elif est.source == "timesync":
        value = (
            f"{est.offset * 1000:+.1f} ms ± {est.uncertainty * 1000:.1f} ms, from"
            " SYSTEM_TIME placed on this clock by TIMESYNC"
        )
    else:
        value = (
            f"{est.offset * 1000:+.1f} ms, from SYSTEM_TIME (the least of the last"
            f" {fc.telemetry.offsets.maxlen or 0} samples; spread"
            f" {est.uncertainty * 1000:.1f} ms)"
        )
    bound = cfg.max_clock_offset_s
    lag = clock_lag_allowed(fc.flavour)
    if cfg.clock_source == "system" and math.isfinite(bound):
        held = f"bound ±{bound * 1000:g} ms"
        if lag:
            held += f" (+{lag * 1000:g} ms of GNSS-time lag allowed for {fc.flavour})"
    elif cfg.clock_source == "fc":
        held = "not bounded: the show runs on the autopilot's clock"
    else:
        held = "not bounded"
    lat = fc.telemetry.position_latency()
    late = "" if lat is None else f"; position samples arrive {lat * 1000:.1f} ms after their time"
    return f"clock offset (system − autopilot) {value}, {held}{late}"
