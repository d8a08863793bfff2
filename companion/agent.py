"""The companion agent's runner: one drone's show, SMDO + DSC on board, safe on its own.

>>> tlog = open_tlog(cfg)                          # companion.backends
>>> agent = Agent(cfg, link, make_autopilot(cfg, tlog=tlog), tlog=tlog)
>>> await agent.open()           # binds the neighbour socket (agent.neighbour_port)
>>> await agent.run()            # until landed (standalone) or cancelled

The decisions are the sans-io :class:`~companion.core.AgentCore`'s; this runner owns the
task group, the sockets, the logs and the ground link, feeds the core the time and the
autopilot's telemetry, and carries out the actions it returns. :func:`run_agents` runs
several agents in one process with an auto-built peer table.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Coroutine, Sequence

import numpy as np

from companion import actions as act
from companion.actions import Action
from companion.agent_config import MAX_START_AHEAD_S, AgentConfig, GcsPolicy, show_id_of
from companion.autopilot import Autopilot
from companion.control_log import ControlLog, LoopStats
from companion.core import AgentCore, AgentStats
from companion.ground_link import AgentStatus, GroundLink, LoadShow, StartAt
from companion.lifecycle import Event, Lifecycle, Phase
from companion.limits import AutopilotLimits, designed_controller
from companion.neighbours import NeighbourLink, NeighbourTable, Peer, auto_peers
from companion.preflight import FcView, Inputs, not_ready
from companion.show_slot import LoadedShow
from companion.start import clock_line, start_sequence
from companion.status import RejectedLog, agent_status, log_run_summary
from companion.tlog import TlogWriter
from shared.errors import SkyformError

__all__ = [
    "MAX_START_AHEAD_S",
    "Agent",
    "AgentConfig",
    "GcsPolicy",
    "LoadedShow",
    "run_agents",
    "show_id_of",
]

log = logging.getLogger("skyform.agent")


class Agent:
    """Runs an :class:`AgentCore` against autopilot ``fc`` and ground link ``ground``."""

    def __init__(
        self,
        config: AgentConfig,
        ground: GroundLink,
        fc: Autopilot,
        *,
        tlog: TlogWriter | None = None,
        wall: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.core = AgentCore(config)
        self.cfg = config
        self.ground = ground
        self.fc = fc
        self.tlog = tlog  # the autopilot link's packet log, closed at the end of the run
        self.wall = wall
        self.mono = monotonic
        self.loop_stats = LoopStats()
        self.limits = AutopilotLimits(config.autopilot_limits)
        self.nlink: NeighbourLink | None = None
        self.interrupted = ""  # the signal that stopped the run ("" when none did)
        self.readiness = ""  # what the start waits for ("" when nothing)
        self._log: ControlLog | None = None
        self._done = asyncio.Event()
        self._rejected = RejectedLog()
        self._tasks: set[asyncio.Task[object]] = set()
        self._stand_down: asyncio.Task[None] | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._bound: tuple[str, int] | None = None

    # ---- the core's state, read through ------------------------------------------------

    @property
    def life(self) -> Lifecycle:
        return self.core.life

    @property
    def show(self) -> LoadedShow | None:
        return self.core.show

    @property
    def stats(self) -> AgentStats:
        return self.core.stats

    @property
    def failsafe(self) -> str:
        return self.core.failsafe

    @property
    def autopilot_limits(self) -> dict[str, float]:
        """The autopilot's guided/offboard limits read at pre-flight, SI by kind."""
        return self.limits.limits

    @property
    def autopilot_params(self) -> dict[str, float]:
        """The raw parameters read with the limits (see :class:`AutopilotLimits`)."""
        return self.limits.params

    def inputs(self) -> Inputs:
        """What the core sees now: the clocks, the autopilot, the ground link."""
        fc = self.fc
        view = FcView(fc.telemetry, fc.link_ok(), fc.handshakes, fc.flavour)
        return Inputs(self.mono(), self.show_clock(), view, self.ground.connected)

    def show_clock(self) -> float:
        """Now, UTC [s], on the clock the show runs on (``clock_source``)."""
        now = self.wall()
        if self.cfg.clock_source == "fc":
            now -= self.clock_offset() or 0.0
        return now

    def clock_offset(self) -> float | None:
        return self.fc.telemetry.clock_offset()

    def show_time(self) -> float | None:
        return self.core.show_time(self.show_clock())

    def own_state(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.core.own_state(self.fc.telemetry)

    def not_ready(self) -> str:
        """What the autopilot still lacks for a guided start ("": nothing)."""
        return not_ready(self.inputs().fc, self.mono())

    def preflight_problem(self) -> str:
        """What stops this vehicle from starting its show now ("" when nothing does)."""
        return self.core.preflight_problem(self.inputs())

    async def check_limits(self) -> None:
        """Read and compare the autopilot's limits (:meth:`AutopilotLimits.check`)."""
        await self.limits.check(self.fc, self.show)
        self.core.limits_problem = self.limits.problem

    async def restore_params(self) -> None:
        await self.limits.put_back(self.fc)

    def design_law(self) -> None:
        """Rebuild this drone's law for the autopilot flown (``design_law``)."""
        show, core = self.show, self.core
        if show is None:
            return
        fc, noisy = self.fc, core.sensor if core.est_params is not None else None
        latency = fc.telemetry.position_latency() or 0.0
        law = designed_controller(self.cfg, show, fc.flavour, self.limits.params, latency, noisy)
        if law is not None:
            show.controller = law

    def log_clock(self, when: str) -> None:
        log.info("%s: %s", when, clock_line(self.fc, self.cfg))

    # ---- set-up ------------------------------------------------------------------------

    async def open(self) -> None:
        """Bind the neighbour socket now (so the port is known before ``run``)."""
        host, port = self.cfg.bind
        self._probe = NeighbourLink(NeighbourTable([], np.zeros(0), 0.0), b"", 0, self.mono)
        await self._probe.open(host, port)
        self._bound = (host, self._probe.port)

    @property
    def neighbour_port(self) -> int:
        assert self._bound is not None, "call open() first"
        return self._bound[1]

    def set_peers(self, peers: dict[int, Peer]) -> None:
        self.cfg.peers = peers
        if self.nlink is not None:
            self.nlink.set_peers(peers)

    # ---- the run -----------------------------------------------------------------------

    async def run(self) -> int:
        """Fly until landed (``exit_when_landed``) or cancelled; 0 on a clean finish."""
        if self._bound is None:
            await self.open()
        if self.cfg.log_dir is not None:
            self._log = ControlLog(self.cfg.log_dir / f"agent-{self.cfg.sysid}.control.csv")
        try:
            async with self.fc, self.ground, self.task_group() as tg:
                tasks = [
                    tg.create_task(self.fc.run(), name="fc"),
                    tg.create_task(self._commands(), name="commands"),
                    tg.create_task(self._control_loop(), name="control"),
                    tg.create_task(self._status_loop(), name="status"),
                ]
                await self._done.wait()
                if self.interrupted:
                    # Stopped from outside (Ctrl-C, SIGTERM): nothing of the run may
                    # command the vehicle any more, then it is landed if it flies.
                    for t in tasks[1:] + list(self._tasks):
                        t.cancel()
                    self._stand_down = tg.create_task(self._land_on_stop(), name="stop")
                    await asyncio.wait({self._stand_down})
                if self.limits.restore:
                    await self.restore_params()
                for t in tasks:
                    t.cancel()
        finally:
            self._log_run_summary()
            self.close()
        return 0 if self.failsafe == "" else 1

    def close(self) -> None:
        """Close the sockets and logs this agent opened (``run`` does, at its end)."""
        if self.nlink is not None:
            self.nlink.close()
        if self._bound is not None:
            self._probe.close()
        if self._log is not None:
            self._log.close()
        if self.tlog is not None:
            self.tlog.close()

    def stop(self) -> None:
        self._done.set()

    def interrupt(self, why: str) -> None:
        """Stop the run from outside (``skyform agent`` on SIGINT / SIGTERM): a vehicle in
        the air is commanded to land first (left streaming nothing, PX4 holds and
        ArduCopter hovers in GUIDED until its battery failsafe). A second call gives up
        waiting for the land's acknowledgement."""
        if self.interrupted:
            if self._stand_down is not None:
                self._stand_down.cancel()
            return
        log.warning("%s: stopping", why)
        self.interrupted = why
        self._done.set()

    async def _land_on_stop(self) -> None:
        phase, tel = self.life.phase, self.fc.telemetry
        why = f"stopped by {self.interrupted} in {phase}"
        airborne = phase in (Phase.ARMED, Phase.TAKEOFF, Phase.SHOW, Phase.HOLD) or (
            phase is Phase.PREFLIGHT and tel.armed
        )
        if phase is Phase.LANDING and tel.mode != "land":
            airborne = True  # the show-end land not taken yet
        if self.core.piloted or phase is Phase.RTL or not airborne:
            # On the ground, returning home on its own, or flown by a pilot: left as is.
            log.warning("%s: the vehicle is left as it is", why)
            return
        self.core.flag(f"{why}: landing")
        if phase is not Phase.PREFLIGHT:
            self.life.fire(Event.LAND, self.mono(), why)
        if not self.fc.link_ok():
            log.error("%s: no flight-controller link to land on", why)
            return
        try:
            async with asyncio.timeout(3.0):
                ok = await self.fc.land()
        except TimeoutError:
            ok = False
        if not ok:
            log.error("%s: the land was not acknowledged", why)

    @contextlib.asynccontextmanager
    async def task_group(self) -> AsyncIterator[asyncio.TaskGroup]:
        """The task group what the agent spawns runs in (the start sequence, autopilot
        commands, offboard entry); those still running are cancelled at its end."""
        async with asyncio.TaskGroup() as tg:
            self._tg = tg
            try:
                yield tg
            finally:
                self._tg = None
                for t in list(self._tasks):
                    t.cancel()

    def done(self) -> bool:
        """Whether the run is over (landed, stopped, or a one-shot start refused)."""
        return self._done.is_set()

    async def wait_done(self) -> None:
        await self._done.wait()

    def spawn(self, coro: Coroutine[object, object, object], name: str) -> None:
        """Run ``coro`` in the run's task group (cancelled when the run ends)."""
        assert self._tg is not None
        task: asyncio.Task[object] = self._tg.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # ---- commands ----------------------------------------------------------------------

    async def _commands(self) -> None:
        async for cmd in self.ground.commands():
            try:
                detail = await self.apply(cmd)
                await self.ground.ack(cmd.command_id, True, detail)
            except SkyformError as exc:
                log.warning("command %s refused: %s", cmd.command_id, exc.message)
                await self.ground.ack(cmd.command_id, False, exc.message)
                if isinstance(cmd, StartAt):
                    self.start_refused(exc.message)

    async def apply(self, cmd: object) -> str:
        """Carry out one ground command; the acknowledgement's detail. A refusal raises
        :class:`~shared.errors.SkyformError`."""
        if isinstance(cmd, LoadShow):
            self._load(cmd)
            return f"slot {cmd.slot} loaded"
        detail, actions = self.core.on_command(cmd, self.inputs())
        await self.perform(actions)
        return detail

    def _load(self, cmd: LoadShow) -> None:
        table = self.core.load(cmd, self.mono()).table
        nl = NeighbourLink(table, cmd.neighbour_key, cmd.show_id, self.mono)
        # Hand the bound socket over (its port is the one the peers know): from the
        # probe on the first load, from the last show's link on every load after.
        nl.adopt(self.nlink if self.nlink is not None else self._probe)
        self.nlink = nl
        peers = self.cfg.peers
        if peers == "auto":
            peers = auto_peers(table.slots, cmd.slot, self.cfg.sysid)
        nl.set_peers(peers or {})

    def start_refused(self, why: str) -> None:
        """A start refused: a one-shot run (``exit_when_landed``) ends, reporting it."""
        if self.cfg.exit_when_landed:
            log.error("start refused: %s", why)
            self.core.flag(f"start refused: {why}")
            self._done.set()

    # ---- carrying out the core's actions -----------------------------------------------

    async def perform(self, actions: Sequence[Action]) -> None:
        """Carry out ``actions`` in order, awaiting each autopilot command's reply."""
        for a in actions:
            if isinstance(a, act.FlightCommand):
                await self._flight_command(a)
            else:
                self._do(a)

    def _do(self, a: Action) -> None:
        """One action from the control tick: autopilot commands are spawned."""
        fc = self.fc
        if isinstance(a, act.Setpoint):
            if a.accel_ned is None and a.pos_ned is None:
                fc.send_velocity(a.vel_ned, 0.0)
            else:
                fc.send_setpoint(a.vel_ned, 0.0, a.accel_ned, a.pos_ned)
        elif isinstance(a, act.SendState):
            assert self.nlink is not None
            self.nlink.send_state(self.cfg.sysid, a.show_time, a.pos, a.vel, a.flags)
        elif isinstance(a, act.LogRow):
            if self._log is not None:
                self._log.row(
                    a.show_time, a.phase, a.pos, a.vel, a.alive, a.estimate, a.command,
                    self.loop_stats.last_jitter, self.clock_offset(),
                )  # fmt: skip
        elif isinstance(a, act.SetLed):
            fc.set_led(a.rgb)
        elif isinstance(a, act.FlightCommand):
            self.spawn(self._flight_command(a), a.kind)
        elif isinstance(a, act.EnterOffboard):
            self.spawn(self._enter_offboard(), "offboard")
        elif isinstance(a, act.LogClock):
            self.log_clock(a.when)
        elif isinstance(a, act.BindRun):
            if self.nlink is not None:  # this run's packets only (see neighbour_packet)
                self.nlink.bind_run(a.utc)
        elif isinstance(a, act.BeginStart):
            self.spawn(start_sequence(self, a.command_id), "start")
        elif isinstance(a, act.RestoreParams):
            if self.limits.restore:
                self.spawn(self.restore_params(), "restore-params")
        elif isinstance(a, act.Finish):
            self._done.set()

    async def _flight_command(self, a: act.FlightCommand) -> bool:
        fc = self.fc
        return await (
            fc.land() if a.kind == "land" else fc.hold() if a.kind == "hold" else fc.rtl()
        )

    async def _enter_offboard(self) -> None:
        await asyncio.sleep(0.25)  # PX4: OFFBOARD only once setpoints stream
        if self.life.phase not in (Phase.TAKEOFF, Phase.SHOW):
            return  # held, landed or sent home meanwhile: offboard now would undo that
        ok = await self.fc.start_offboard()
        phase = self.life.phase
        if phase not in (Phase.TAKEOFF, Phase.SHOW):
            # A hold, land or RTL came while the mode change was in flight (its acks
            # wait, its resends follow): the autopilot may have taken offboard after
            # that command. Say it again, or it sits in offboard with no setpoints.
            if self.core.piloted:
                return  # a pilot's mode took over meanwhile: the next tick stands off
            log.warning("%s while entering offboard: sent again", phase)
            if phase is Phase.HOLD:
                await self.fc.hold()
            elif phase is Phase.LANDING:
                await self.perform(
                    self.core.land("sent again after entering offboard", self.mono())
                )
            elif phase is Phase.RTL:
                await self.fc.rtl()
            return
        if not ok:
            log.warning("autopilot refused offboard/guided; retrying")
            self.core.offboard_refused()

    # ---- control loop ------------------------------------------------------------------

    async def _control_loop(self) -> None:
        period = 1.0 / self.cfg.rate
        # The first deadline is the next point of this agent's phase grid (> now).
        t0 = (math.floor(self.mono() / period) + self.cfg.phase % 1.0) * period
        k = 0
        last: float | None = None
        while True:
            k += 1
            target = t0 + k * period
            delay = target - self.mono()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -5 * period:
                skip = int(-delay / period)
                k += skip  # fell behind: skip, do not spiral (each skipped deadline missed)
                self.loop_stats.skip(skip)
            start = self.mono()
            cpu0 = time.thread_time()
            self.loop_stats.jitter(start - target)
            # The observers and filters integrate the time that really passed: a late
            # tick integrated as one nominal period would read as a disturbance.
            dt = period if last is None else min(max(start - last, 0.5 * period), 5 * period)
            last = start
            self.tick(dt)
            # CPU, not wall time: on a shared board a preempted tick is not a costly one.
            self.loop_stats.cpu(time.thread_time() - cpu0)

    def tick(self, dt: float) -> None:
        """One control tick of ``dt`` [s]: the core's step, its actions carried out (the
        autopilot commands among them spawned into the run's task group)."""
        if self.core.show is None:
            return
        for a in self.core.step(self.inputs(), dt):
            self._do(a)

    # ---- status ------------------------------------------------------------------------

    def status(self) -> AgentStatus:
        """What the agent publishes to the ground (at 2 Hz while it runs)."""
        now = self.mono()
        preflight = None
        if self.show is not None and self.life.phase is Phase.LOADED:
            preflight = self.preflight_problem()
        return agent_status(
            self.core, self.fc, self.nlink, self.loop_stats, now, self.show_clock(),
            readiness=self.readiness, limits=self.autopilot_limits, preflight=preflight,
        )  # fmt: skip

    def log_rejected(self) -> None:
        """Neighbour packets refused since the last line, at most every REJECTED_LOG_S."""
        if self.show is not None:
            self._rejected.log(self.show.table.rejected, self.mono())

    async def _status_loop(self) -> None:
        while True:
            await self.ground.publish_state(self.status())
            self.log_rejected()
            await asyncio.sleep(0.5)

    def _log_run_summary(self) -> None:
        log_run_summary(self.loop_stats, self.show, self.nlink)


async def run_agents(agents: Sequence[Agent]) -> list[int]:
    """Run several agents in one process: bind all, exchange ports, fly; their exit codes.

    Each agent's config ``peers`` is replaced by a loopback table of the others (slot k
    is taken as the agent with sysid k + offset, i.e. agents[k-1] flies slot k).
    """
    for a in agents:
        await a.open()
    peers = {
        i + 1: Peer(i + 1, a.cfg.sysid, "127.0.0.1", a.neighbour_port) for i, a in enumerate(agents)
    }
    for a in agents:
        a.cfg.peers = peers
    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(a.run(), name=f"agent-{a.cfg.sysid}") for a in agents]
    return [t.result() for t in tasks]
