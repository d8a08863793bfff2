"""The autopilot's guided/offboard limits against the show's, and the law designed for it.

:class:`AutopilotLimits` reads the limits at pre-flight (``LIMIT_PARAMS``), compares them
with what the show needs (:func:`show_needs`), raises them for the show where asked
(restored after) and says why a start is refused. :func:`designed_controller` rebuilds
the law for the autopilot flown from the parameters read (shared.control.design).
"""

from __future__ import annotations

import asyncio
import logging
from typing import Literal

import numpy as np

from companion.agent_config import AgentConfig
from companion.autopilot import Autopilot, Flavour
from companion.autopilot_flavours import flavour_of
from companion.show_slot import LoadedShow
from shared.control.autopilot import AutopilotParams
from shared.control.design import EKF_VEL_NOISE, autopilot_gains
from shared.control.factory import Controller, make_controller
from shared.sensors import SensorSpec

__all__ = ["AutopilotLimits", "designed_controller", "show_needs"]

log = logging.getLogger("skyform.agent")


def show_needs(show: LoadedShow) -> dict[str, tuple[float, float]]:
    """Per limit kind (see :attr:`AutopilotLimits.limits`): (what this slot's plan itself
    reaches, the show's limit) [m/s, m/s²], the plan sampled every 0.1 s. The
    controller's commands are saturated at the show's limits, so an autopilot that
    allows less clips the law's corrections; one that allows less than the plan
    cannot fly it."""
    lim = show.cs.show.limits
    sm = show.cs.rows([show.slot - 1]).sample(np.arange(0.0, show.cs.duration, 0.1))
    v, a = sm.vel[:, 0], sm.acc[:, 0]
    vxy = float(np.hypot(v[:, 0], v[:, 1]).max(initial=0.0))
    axy = float(np.hypot(a[:, 0], a[:, 1]).max(initial=0.0))
    up, dn = float(v[:, 2].max(initial=0.0)), float(-v[:, 2].min(initial=0.0))
    aup, adn = float(a[:, 2].max(initial=0.0)), float(-a[:, 2].min(initial=0.0))
    return {
        "speed_xy": (vxy, lim.max_speed_xy),
        "speed_up": (up, lim.max_speed_up),
        "speed_down": (dn, lim.max_speed_down),
        "accel_xy": (axy, lim.max_accel),
        "accel_up": (aup, lim.max_accel),
        "accel_down": (adn, lim.max_accel),
    }


class AutopilotLimits:
    """The limits read at pre-flight and what was changed for the show.

    ``limits``: SI (m/s, m/s², m/s³) by kind ("speed_xy", "speed_up", "speed_down",
    "accel_xy", "accel_up", "accel_down", "jerk_xy", "jerk_z"); ``params``: the raw
    parameters as the autopilot reports them (its own units: what
    shared.control.autopilot.AutopilotParams.from_params reads, the loop gains too), as
    they are after any --set-limits change; ``problem``: why a start is refused ("")."""

    def __init__(self, mode: Literal["warn", "check", "set"]) -> None:
        self.mode = mode
        self.limits: dict[str, float] = {}
        self.params: dict[str, float] = {}
        self.problem = ""
        self.restore: dict[str, float] = {}  # parameters set for the show: their old values

    async def check(self, fc: Autopilot, show: LoadedShow | None) -> None:
        """Read the limits and compare them with the show's (:func:`show_needs`). A limit
        below the show's is logged; with mode "set" it is raised to the show's (logged,
        the old value restored after the show); with "check" a limit below what the plan
        itself needs refuses the start (``problem`` names the parameter, its value and
        what the show needs). An autopilot that does not answer a parameter is not held
        to it."""
        self.problem = ""
        read = getattr(fc, "read_params", None)
        fl = flavour_of(fc.flavour)
        table = fl.limit_params
        if read is None or not table or show is None or not fc.link_ok():
            return
        # the rest of the parameter set the law is designed from, read with the limits
        names = list(dict.fromkeys([*table, *fl.design_params]))
        try:
            async with asyncio.timeout(10.0):
                got: dict[str, float] = await read(names)
        except TimeoutError:
            got = {}
        self.params = dict(got)
        self.limits = {}
        for name, value in got.items():
            if name not in table:
                continue
            kind, scale = table[name]
            for k in ("accel_up", "accel_down") if kind == "accel_z" else (kind,):
                self.limits[k] = value * scale
        missing = [n for n in table if n not in got]
        if missing:
            log.info("autopilot limits not reported (not checked): %s", ", ".join(missing))
        needs = show_needs(show)
        applied = fl.applied_limits
        refuse: list[str] = []
        for name, value in got.items():
            if name not in table:
                continue
            kind, scale = table[name]
            kinds = ("accel_up", "accel_down") if kind == "accel_z" else (kind,)
            if kinds[0] not in needs:
                continue  # jerk: read and exposed, the show states no jerk limit
            if kind not in applied:
                continue  # not applied to guided / offboard setpoints (PX4 MPC_ACC_*)
            plan = max(needs[k][0] for k in kinds)
            limit = max(needs[k][1] for k in kinds)
            have = value * scale
            if have >= limit - 1e-9:
                continue
            unit = "m/s" if kind.startswith("speed") else "m/s²"
            said = (
                f"{name} = {value:g} ({have:.2f} {unit}) < the show's limit {limit:g} {unit}"
                f" (its plan reaches {plan:.2f} {unit})"
            )
            if self.mode == "set":
                setp = getattr(fc, "set_param", None)
                new = limit / scale
                if setp is not None and await setp(name, new):
                    self.restore.setdefault(name, value)
                    self.params[name] = new
                    for k in kinds:
                        self.limits[k] = limit
                    log.warning("autopilot limit set for the show: %s -> %g", said, new)
                    continue
                refuse.append(f"{said}; setting it to {new:g} was refused")
            elif plan > have and self.mode == "check":
                refuse.append(
                    f"{said}; set {name} to at least {plan / scale:.3g} on the autopilot"
                    " or run with --set-limits (raised for the flight, restored after)"
                )
            else:
                log.warning("autopilot limit below the show's (commands clipped): %s", said)
        if refuse:
            self.problem = "autopilot limit below the show: " + "; ".join(refuse)
        log.info(
            "autopilot limits: %s",
            ", ".join(f"{k} {v:.2f}" for k, v in sorted(self.limits.items())) or "none",
        )

    async def put_back(self, fc: Autopilot) -> None:
        """Put back the parameters set for the show (logged; a refusal is reported)."""
        setp = getattr(fc, "set_param", None)
        pending, self.restore = self.restore, {}
        if setp is None:
            return
        for name, value in pending.items():
            try:
                async with asyncio.timeout(5.0):
                    ok = await setp(name, value)
            except TimeoutError:
                ok = False
            if ok:
                log.info("autopilot limit restored after the show: %s = %g", name, value)
            else:
                log.error("could not restore %s to %g on the autopilot", name, value)


def designed_controller(
    cfg: AgentConfig,
    show: LoadedShow,
    flavour: Flavour | None,
    params: dict[str, float],
    latency_s: float,
    sensor: SensorSpec | None,
) -> Controller | None:
    """This drone's law designed for the autopilot flown (``cfg.design_law``): gains from
    the parameter set read at pre-flight and the measured position latency [s]
    (shared.control.design); None where nothing is designed. An autopilot that
    answered no parameter is flown at its flavour's stock values; the show's own gain
    overrides still win. ``sensor``: the estimator's sensor (None: no estimator)."""
    kind = flavour_of(flavour).params_kind
    if not cfg.design_law or not kind:
        return None
    if cfg.controller not in ("smdo-dsc", "dsc"):
        return None  # the baselines have no gains to design
    ap = AutopilotParams.from_params(params, kind)
    noise = EKF_VEL_NOISE
    if sensor is not None:
        # the estimate is current at the loop time; its velocity as noisy as the spec's
        latency_s, noise = 0.0, sensor.vel_white
    gains = autopilot_gains(
        ap, delay_s=latency_s, control_period_s=1.0 / cfg.rate, vel_noise_mps=noise
    ).with_overrides(show.cs.show.controller)
    log.info(
        "law designed for %s: k1 %.2f /s (z %.2f), lag %.2f s (z %.2f), "
        "accel %.2f/%.2f m/s², jerk %.1f/%.1f m/s³, latency %.0f ms",
        kind, gains.k1, gains.k1 if gains.k1_z is None else gains.k1_z, gains.tau_v,
        gains.tau_gamma, gains.accel_xy, gains.accel_z,
        gains.jerk_xy, gains.jerk_z, latency_s * 1000,
    )  # fmt: skip
    return make_controller(cfg.controller, 1, gains, show.limits)
