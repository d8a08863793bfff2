"""The companion agent: one drone's show, SMDO + DSC on board, safe on its own.

>>> agent = Agent(AgentConfig(sysid=1, fc=parse_fc_url("udpout://127.0.0.1:14540")), link)
>>> await agent.open()           # binds the neighbour socket (agent.neighbour_port)
>>> await agent.run()            # until landed (standalone) or cancelled

:func:`run_agents` runs several agents in one process with an auto-built peer table.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import math
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from companion.autopilot import (
    APPLIED_LIMITS,
    GNSS_CLOCK_LAG_S,
    LIMIT_PARAMS,
    Autopilot,
    FcUrl,
    Flavour,
)
from companion.control_log import ControlLog, LoopStats
from companion.ground_link import (
    Abort,
    AgentStatus,
    GroundLink,
    Hold,
    Land,
    LoadShow,
    Rtl,
    StartAt,
)
from companion.lifecycle import Event, Lifecycle, Phase
from companion.lights import LightCue
from companion.neighbours import NeighbourLink, NeighbourTable, Peer, auto_peers
from companion.safety import fence_polygon, predicted_breach
from shared.control.autopilot import ARDUCOPTER_PARAM_NAMES, PX4_PARAM_NAMES, AutopilotParams
from shared.control.design import EKF_VEL_NOISE, autopilot_gains, noisy_velocity_gains
from shared.control.estimator import Estimator, EstimatorParams
from shared.control.factory import Controller, make_controller
from shared.control.gains import CommandLimits, Gains
from shared.control.types import Command, FleetState, Reference
from shared.errors import ConfigError, SkyformError
from shared.fleet_protocol import START_CANCELLED
from shared.geodesy import GeoOrigin, geodetic_to_local
from shared.neighbour_packet import StateFlags
from shared.sensors import parse_sensor
from shared.show.evaluate import CompiledShow, compile_show
from shared.show.load import parse_show
from shared.topology import build_graph

__all__ = [
    "MAX_START_AHEAD_S",
    "Agent",
    "AgentConfig",
    "LoadedShow",
    "run_agents",
    "show_id_of",
]

log = logging.getLogger("skyform.agent")
GcsPolicy = Literal["continue", "hold", "land"]


_FLYING = StateFlags.ARMED | StateFlags.AIRBORNE
# Phases in which the agent flies the vehicle (or waits on the autopilot's own hold,
# land or return): an autopilot found in a pilot's stick mode there was taken over.
_PILOT_WATCH = (Phase.TAKEOFF, Phase.SHOW, Phase.HOLD, Phase.LANDING, Phase.RTL)
_FLYING_SHOW = _FLYING | StateFlags.IN_SHOW
# A start further ahead than this [s] is refused (the GCS's start, ``--start-at``).
MAX_START_AHEAD_S = 86400.0
REJECTED_LOG_S = 10.0  # at most one "neighbour packets rejected" line per this [s]
# The rest of the parameter set the law can be designed from (shared.control.design),
# read with the limits.
DESIGN_PARAMS: dict[Flavour | None, tuple[str, ...]] = {
    Flavour.ARDUPILOT: ARDUCOPTER_PARAM_NAMES,
    Flavour.PX4: PX4_PARAM_NAMES,
}
LINK_SILENCE_S = 1.5  # no heartbeat / position for this long [s]: not heard / not arriving
# EKF_STATUS_REPORT / ESTIMATOR_STATUS flags a guided start needs set, and those it
# needs clear (ESTIMATOR_STATUS_FLAGS, shared by ArduPilot and PX4).
_EKF_NEEDS = ((16, "no absolute horizontal position"), (32, "no absolute vertical position"))
_EKF_BAD = ((128, "constant-position mode"), (1024, "not initialised"), (32768, "GNSS glitch"))


def show_id_of(show_json: str) -> int:
    """A 32-bit show id: the first four bytes of SHA-256 of the show text."""
    return int.from_bytes(hashlib.sha256(show_json.encode()).digest()[:4], "little")


@dataclass
class AgentConfig:
    """Everything ``skyform agent`` takes (seconds, metres, Hz)."""

    sysid: int
    fc: FcUrl
    api: Literal["pymavlink", "mavsdk"] = "pymavlink"
    autopilot: Literal["auto", "ardupilot", "px4"] = "auto"
    bind: tuple[str, int] = ("127.0.0.1", 0)
    peers: dict[int, Peer] | Literal["auto"] | None = "auto"
    rate: float = 50.0
    log_dir: Path | None = None
    gcs_policy: GcsPolicy = "continue"
    gcs_timeout_s: float = 5.0
    max_clock_offset_s: float = 0.05
    clock_source: Literal["system", "fc"] = "system"
    low_battery: float = 0.20
    home_tolerance_m: float = 2.0
    air_floor_m: float = 1.5  # reference altitude floor while airborne in the show
    air_floor_blend_m: float = 1.5  # the plan joins the floor within ± this at most [m]
    air_floor_accel: float = 3.0  # vertical acceleration the floor join asks at most [m/s²]
    breach_horizon_s: float = 1.5
    hold_then_land_s: float = 2.0
    takeoff_timeout_s: float = 30.0
    # Touchdown without a landed state (an autopilot that sends no EXTENDED_SYS_STATE):
    # disarmed, within this of the home's altitude and slower than this [m, m/s].
    ground_alt_m: float = 1.0
    ground_speed: float = 0.5
    # How long the start waits for the autopilot to be ready (heartbeat, streams, its
    # estimator using GNSS, a position, battery, UTC) before the pre-flight names what is
    # missing [s]: ArduCopter's EKF takes ~40 s after boot to use GNSS.
    connect_timeout_s: float = 120.0
    # Design the law for the autopilot flown (shared.control.design) from the parameters
    # read at pre-flight: its shaping lag and limits, its own loop closing step 2. On by
    # default on the command line; the wire rehearsal's SITL flies a first-order velocity
    # loop, which the default gains are tuned for.
    design_law: bool = False
    # The autopilot's guided/offboard limits against the show's (see Agent.check_limits):
    # "warn" logs a gap, "check" also refuses a show whose plan needs more than the
    # autopilot allows, "set" raises every limit below the show's to it (restored after).
    autopilot_limits: Literal["warn", "check", "set"] = "warn"
    land_retry_s: float = 3.0  # landing but the autopilot not in land mode: ask again
    arm_lead_s: float = 30.0  # arm and take off this long before t = 0, not at the command
    max_start_ahead_s: float = MAX_START_AHEAD_S  # a start further ahead is refused
    # How far into the show [s of show time] a drone may still leave the ground. A start
    # received later is refused; a start sequence still on the ground later (waiting for
    # telemetry, a slow arm) stands down rather than climb into the formation mid-show.
    # The show's first seconds are on the ground at the homes: a second late is harmless.
    late_start_s: float = 2.0
    # A one-shot run (standalone: one show, no GCS to retry): exit once landed, or with
    # status 1 when its start is refused (nobody else would tell the operator).
    exit_when_landed: bool = True
    controller: str = "smdo-dsc"
    # What the autopilot's position telemetry is (shared.sensors: a preset or a spec
    # string). "none": taken as it comes, the law stepped on each sample at its sample
    # time; otherwise an estimator (shared.control.estimator, the rehearsal's) fuses each
    # sample at its own time and carries it to the loop time, the law stepped every tick.
    sensor: str = "none"
    reference_block: int = 50  # ticks of show reference sampled at once (0: exact each tick)
    # Where in the control period this agent ticks (0..1): ticks sit on a grid of the
    # monotonic clock at (k + phase) · period, so agents sharing a CPU that are given
    # spread phases take turns instead of all waking at the same instant.
    phase: float = 0.0


class ReferenceBlocks:
    """The show's reference sampled ahead on a grid (one vectorised evaluation per block)
    and linearly interpolated in between: per tick this costs a few array ops instead of
    a full show evaluation. With a 20 ms grid the interpolation error is below
    h²/8 · |a| (0.2 mm at 4 m/s²). ``block`` 0 evaluates the show exactly every call."""

    def __init__(self, cs: CompiledShow, step_s: float, block: int) -> None:
        self.cs, self.h, self.block = cs, step_s, block
        self.t0 = math.inf
        # The seven reference arrays of the block side by side, one row per grid point,
        # so that a tick interpolates them all with one array expression.
        self._flat = np.zeros((0, 0))
        self._parts: list[tuple[int, int, tuple[int, ...]]] = []

    def at(self, t: float) -> Reference:
        if self.block <= 0:
            return self.cs.reference(t)
        h = self.h
        x = (t - self.t0) / h
        if not 0.0 <= x < self.block:
            self.t0 = math.floor(t / h) * h
            ts = np.minimum(self.t0 + np.arange(self.block + 1) * h, self.cs.duration)
            sm = self.cs.sample(ts)
            arrays = (
                sm.pos, sm.vel, sm.acc, sm.leader.pos, sm.leader.vel, sm.offset, sm.offset_vel,
            )  # fmt: skip
            rows = self.block + 1
            self._flat = np.concatenate([a.reshape(rows, -1) for a in arrays], axis=1)
            self._parts, start = [], 0
            for a in arrays:
                size = a[0].size
                self._parts.append((start, start + size, a.shape[1:]))
                start += size
            x = (t - self.t0) / h
        i = min(int(x), self.block - 1)
        f = x - i
        g = 1.0 - f
        flat = self._flat
        row = flat[i] * g + flat[i + 1] * f
        return Reference(*(row[a:b].reshape(shape) for a, b, shape in self._parts))


@dataclass
class LoadedShow:
    cs: CompiledShow
    slot: int
    key: bytes
    show_id: int
    table: NeighbourTable
    controller: Controller
    limits: CommandLimits
    home: np.ndarray  # (3,) planned ground home of this slot, local frame
    start_utc: float | None = None
    refs: ReferenceBlocks | None = None
    lights: LightCue | None = None
    fence: list[tuple[float, float]] | None = None  # the geofence polygon, local [m]

    def __post_init__(self) -> None:
        self.home_t = (float(self.home[0]), float(self.home[1]), float(self.home[2]))
        self.n_nbr = len(self.table.slots)
        self.nbr_rows = range(1, self.n_nbr + 1)  # their rows in the reference (see _load)


@dataclass
class AgentStats:
    ticks: int = 0
    setpoints: int = 0
    track_err: list[float] = field(default_factory=list)
    max_setpoint_xy: float = 0.0
    failsafes: list[str] = field(default_factory=list)


class Agent:
    def __init__(
        self,
        config: AgentConfig,
        ground: GroundLink,
        *,
        wall: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 1 <= config.sysid <= 255:
            raise ConfigError("bad --sysid", where=str(config.sysid), why="1..255")
        if not 1.0 <= config.rate <= 400.0:
            raise ConfigError("bad --rate", where=str(config.rate), why="1..400 Hz")
        self.cfg = config
        self.ground = ground
        self.wall = wall
        self.mono = monotonic
        self.life = Lifecycle()
        self.stats = AgentStats()
        self.loop_stats = LoopStats()
        self.show: LoadedShow | None = None
        self.failsafe = ""
        self.fc: Autopilot = self._make_autopilot()
        self.nlink: NeighbourLink | None = None
        self._log: ControlLog | None = None
        self._done = asyncio.Event()
        self._streaming_since: float | None = None
        self._offboard_pending = False
        self._fc_was_ok = True
        self._fc_up_once = False  # the link has been up since the agent started
        self._handshakes_seen = 0  # fc.handshakes when the agent last looked
        self._rejected_logged: dict[str, int] = {}
        self._rejected_log_at = -math.inf  # monotonic s of the last rejected-packets line
        self._gcs_lost_at: float | None = None
        self._land_at: float | None = None
        self._land_asked: float | None = None  # when a land was last sent (monotonic)
        self._armed_seen = False  # the autopilot reported armed since this flight's arm
        # A pilot took the vehicle over (the autopilot in a stick mode): the agent sends it
        # nothing more (no setpoint, land, hold or offboard) until the GCS commands it.
        self._pilot = False
        self._tasks: set[asyncio.Task[object]] = set()
        self.interrupted = ""  # the signal that stopped the run ("" when none did)
        self._stand_down: asyncio.Task[None] | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._bound: tuple[str, int] | None = None
        # The autopilot's guided/offboard limits read at pre-flight, SI (m/s, m/s², m/s³)
        # by kind ("speed_xy", "speed_up", "speed_down", "accel_xy", "accel_up",
        # "accel_down", "jerk_xy", "jerk_z"); in autopilot_params the raw parameters as
        # the autopilot reports them (its own units: what
        # shared.control.autopilot.AutopilotParams.from_params reads, the loop gains too),
        # as they are after any --set-limits change.
        self.autopilot_limits: dict[str, float] = {}
        self.autopilot_params: dict[str, float] = {}
        self._limits_problem = ""
        self._restore: dict[str, float] = {}  # parameters set for the show: their old values
        self.readiness = ""  # what the start waits for ("" when nothing)
        self._seen_seq = 0  # the last position sample the controller used
        self._seen_stamp: float | None = None
        self._seen_time = 0.0
        self._sensor = parse_sensor(config.sensor)
        self._est_params = EstimatorParams.for_sensor(self._sensor, 1.0 / config.rate)
        self._est: Estimator | None = None  # made afresh for each flight (see _estimate)
        self._est_seq = 0  # the last position sample the estimator fused
        self._est_raw: tuple[object, object] = (None, None)  # and its (NED pos, vel)

    # ---- construction ------------------------------------------------------------------

    def _make_autopilot(self) -> Autopilot:
        cfg = self.cfg
        expect = None if cfg.autopilot == "auto" else Flavour(cfg.autopilot)
        if cfg.api == "mavsdk":
            from companion.mavsdk_fc import MavsdkAutopilot

            return MavsdkAutopilot(
                cfg.fc, cfg.sysid, expect=expect, monotonic=self.mono, wall=self.wall
            )
        tlog = None
        if cfg.log_dir is not None:
            from companion.tlog import TlogWriter

            tlog = TlogWriter(cfg.log_dir / f"agent-{cfg.sysid}.tlog")
        from companion.pymavlink_fc import PymavlinkAutopilot

        return PymavlinkAutopilot(
            cfg.fc, cfg.sysid, expect=expect, tlog=tlog, monotonic=self.mono, wall=self.wall
        )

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

    # ---- the run -----------------------------------------------------------------------

    async def run(self) -> int:
        """Fly until landed (``exit_when_landed``) or cancelled; 0 on a clean finish."""
        if self._bound is None:
            await self.open()
        if self.cfg.log_dir is not None:
            self._log = ControlLog(self.cfg.log_dir / f"agent-{self.cfg.sysid}.control.csv")
        try:
            async with self.fc, self.ground, asyncio.TaskGroup() as tg:
                self._tg = tg
                fc_task = tg.create_task(self.fc.run(), name="fc")
                tasks = [
                    fc_task,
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
                if self._restore:
                    await self._restore_params()
                for t in tasks + list(self._tasks):
                    t.cancel()
        finally:
            self._tg = None
            self._log_run_summary()
            if self.nlink is not None:
                self.nlink.close()
            self._probe.close()
            if self._log is not None:
                self._log.close()
            tl = getattr(self.fc, "_tlog", None)
            if tl is not None:
                tl.close()
        return 0 if self.failsafe == "" else 1

    def stop(self) -> None:
        self._done.set()

    def _log_run_summary(self) -> None:
        """The control loop's timing and the neighbour packets refused, once at the end."""
        loop = self.loop_stats.summary()
        if loop:
            log.info(
                "control loop: jitter p50 %.2f ms, p99 %.2f ms; CPU per tick p50 %.2f ms,"
                " p99 %.2f ms; %d skips over %d deadlines",
                loop["jitter_p50_ms"], loop["jitter_p99_ms"], loop["cpu_p50_ms"],
                loop["cpu_p99_ms"], loop["skipped"], loop["skipped_ticks"],
            )  # fmt: skip
        if self.show is not None and self.nlink is not None:
            rej = dict(self.show.table.rejected)
            log.info(
                "neighbour packets: %d accepted, rejected %s",
                self.nlink.accepted,
                _counts(rej) if rej else "none",
            )

    def interrupt(self, why: str) -> None:
        """Stop the run from outside (``skyform agent`` on SIGINT / SIGTERM): a vehicle in
        the air is commanded to land first (it was left streaming nothing, so PX4 held
        and ArduCopter hovered in GUIDED until its battery failsafe; and SIGTERM, the way
        a service manager stops the agent, ended the process with both logs empty).
        A second call gives up waiting for the land's acknowledgement."""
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
        if self._pilot or phase is Phase.RTL or not airborne:
            # On the ground, returning home on its own, or flown by a pilot: left as is.
            log.warning("%s: the vehicle is left as it is", why)
            return
        self._flag(f"{why}: landing")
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

    def _spawn(self, coro: Coroutine[object, object, object], name: str) -> None:
        assert self._tg is not None
        task: asyncio.Task[object] = self._tg.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # ---- commands ----------------------------------------------------------------------

    async def _commands(self) -> None:
        async for cmd in self.ground.commands():
            try:
                detail = await self._apply(cmd)
                await self.ground.ack(cmd.command_id, True, detail)
            except SkyformError as exc:
                log.warning("command %s refused: %s", cmd.command_id, exc.message)
                await self.ground.ack(cmd.command_id, False, exc.message)
                if isinstance(cmd, StartAt):
                    self._start_refused(exc.message)

    async def _apply(self, cmd: object) -> str:
        now = self.mono()
        if isinstance(cmd, LoadShow):
            self._load(cmd)
            return f"slot {cmd.slot} loaded"
        if isinstance(cmd, StartAt):
            if self.show is None or self.life.phase is not Phase.LOADED:
                raise ConfigError(
                    "cannot start", where=str(self.life.phase), why="load a show first"
                )
            late = self._too_late(self._show_clock() - cmd.utc)
            if late:
                raise ConfigError("start too late", why=late)
            lead = cmd.utc - self.wall()
            if lead > self.cfg.max_start_ahead_s:
                raise ConfigError(
                    "start too far ahead",
                    where=f"in {lead:.4g} s",
                    why=f"at most {self.cfg.max_start_ahead_s:g} s",
                )
            self.show.start_utc = cmd.utc
            if self._preflight_inputs():  # else the sequence waits for them, then checks
                problem = self.preflight_problem()
                if problem:
                    self.show.start_utc = None
                    raise ConfigError("pre-flight failed", where=str(self.life.phase), why=problem)
            self.life.fire(Event.START, now, f"start at {cmd.utc:.3f}")
            if self.nlink is not None:  # this run's packets only (see neighbour_packet)
                self.nlink.bind_run(cmd.utc)
            self._spawn(self._start_sequence(cmd.command_id), "start")
            return "starting"
        if self.life.phase is Phase.PREFLIGHT and isinstance(cmd, Hold | Land | Abort | Rtl):
            # Not yet armed (or arming): any of these means "do not go". The start
            # sequence sees the phase change after each of its awaits and stands down.
            assert self.show is not None
            self.show.start_utc = None
            self.life.fire(Event.ABORT, now, f"{START_CANCELLED} ({type(cmd).__name__.lower()})")
            return START_CANCELLED
        if isinstance(cmd, Hold | Land | Abort | Rtl):
            self._pilot = False  # the operator's own command: the agent flies it again
        if isinstance(cmd, Hold):
            await self._hold("commanded")
        elif isinstance(cmd, Land | Abort):
            await self._land("commanded" if isinstance(cmd, Land) else "abort")
        elif isinstance(cmd, Rtl) and self.life.fire(Event.RTL, now, "commanded"):
            await self.fc.rtl()
        return str(self.life.phase)

    def _load(self, cmd: LoadShow) -> None:
        if self.life.phase not in (Phase.IDLE, Phase.LOADED, Phase.LANDED):
            # In flight, or between start and take-off: the start sequence flies the show
            # it was started with; a new one must wait until this one is cancelled or over.
            raise ConfigError("cannot load a show now", where=str(self.life.phase))
        show = parse_show(cmd.show_json, source="load show")
        if not 1 <= cmd.slot <= show.drones:
            raise ConfigError("bad slot", where=str(cmd.slot), why=f"the show has 1..{show.drones}")
        cs = compile_show(show)
        graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
        row = cmd.slot - 1
        w = graph.weight[row]
        keep = w > 0
        slots = [int(j) + 1 for j in graph.nbr[row][keep]]
        table = NeighbourTable(slots, np.asarray(w[keep], dtype=np.float64), float(graph.pin[row]))
        limits = CommandLimits.from_show(show.limits)
        gains = Gains().with_overrides(show.controller)
        if self._est_params is not None:  # a noisy measured velocity, as the rehearsal's
            gains = noisy_velocity_gains(gains, self._sensor.vel_white)
        home = np.array(cs.homes[row], dtype=np.float64)
        home[2] = 0.0
        # Only this drone and its neighbours are evaluated each tick: row 0 is ours,
        # rows 1..K the neighbours in table order.
        mine = cs.rows([row] + [s - 1 for s in slots])
        self.show = LoadedShow(
            cs, cmd.slot, cmd.neighbour_key, cmd.show_id, table,
            make_controller(self.cfg.controller, 1, gains, limits), limits, home,
            refs=ReferenceBlocks(mine, 1.0 / self.cfg.rate, self.cfg.reference_block),
            lights=LightCue(mine, row=0),
            fence=fence_polygon(show),
        )  # fmt: skip
        nl = NeighbourLink(table, cmd.neighbour_key, cmd.show_id, self.mono)
        # Hand the bound socket over (its port is the one the peers know): from the
        # probe on the first load, from the last show's link on every load after.
        nl.adopt(self.nlink if self.nlink is not None else self._probe)
        self.nlink = nl
        self._est = None
        peers = self.cfg.peers
        if peers == "auto":
            peers = auto_peers(slots, cmd.slot, self.cfg.sysid)
        nl.set_peers(peers or {})
        self.life.fire(Event.LOAD, self.mono(), f"{show.name!r} slot {cmd.slot}")

    def set_peers(self, peers: dict[int, Peer]) -> None:
        self.cfg.peers = peers
        if self.nlink is not None:
            self.nlink.set_peers(peers)

    # ---- clocks ------------------------------------------------------------------------

    def clock_offset(self) -> float | None:
        return self.fc.telemetry.clock_offset()

    def _clock_lag_allowed(self) -> float:
        """How far the autopilot's UTC may lag the system's for its flavour's GNSS time
        source [s] (see companion.autopilot.GNSS_CLOCK_LAG_S)."""
        return GNSS_CLOCK_LAG_S.get(self.fc.flavour, 0.0)

    def _log_clock(self, when: str) -> None:
        """The clock offset, its uncertainty, where it comes from and the bound it is
        held to."""
        est = self.fc.telemetry.clock_estimate()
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
                f" {self.fc.telemetry.offsets.maxlen or 0} samples; spread"
                f" {est.uncertainty * 1000:.1f} ms)"
            )
        bound = self.cfg.max_clock_offset_s
        lag = self._clock_lag_allowed()
        held = (
            f"bound ±{bound * 1000:g} ms"
            + (
                f" (+{lag * 1000:g} ms of GNSS-time lag allowed for {self.fc.flavour})"
                if lag
                else ""
            )
            if self.cfg.clock_source == "system" and math.isfinite(bound)
            else "not bounded: the show runs on the autopilot's clock"
            if self.cfg.clock_source == "fc"
            else "not bounded"
        )
        lat = self.fc.telemetry.position_latency()
        late = (
            "" if lat is None else f"; position samples arrive {lat * 1000:.1f} ms after their time"
        )
        log.info("%s: clock offset (system − autopilot) %s, %s%s", when, value, held, late)

    def show_time(self) -> float | None:
        if self.show is None or self.show.start_utc is None:
            return None
        return self._show_clock() - self.show.start_utc

    def _show_clock(self) -> float:
        """Now, UTC [s], on the clock the show runs on (``clock_source``)."""
        now = self.wall()
        if self.cfg.clock_source == "fc":
            off = self.clock_offset()
            now -= off or 0.0
        return now

    def _too_late(self, ts: float | None) -> str:
        """Why a drone still on the ground at show time ``ts`` must not leave it ("": it may)."""
        lim = self.cfg.late_start_s
        if ts is None or ts <= lim:
            return ""
        return f"the show started {ts:.1f} s ago; a start may be at most {lim:g} s late"

    # ---- own state ---------------------------------------------------------------------

    def own_state(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Own position (home + NED → local) and velocity, local frame (3,) [m, m/s]."""
        t = self.fc.telemetry
        if self.show is None or t.pos_ned is None or t.vel_ned is None:
            return None
        axes = self.show.cs.axes  # the autopilot's NED is north-aligned, the show's x may not be
        x, y, z = axes.from_ned(t.pos_ned)
        h = self.show.home_t
        pos = np.array((h[0] + x, h[1] + y, h[2] + z))
        return pos, np.array(axes.from_ned(t.vel_ned), dtype=np.float64)

    def _estimate(
        self, st: tuple[np.ndarray, np.ndarray], now: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Own (position, velocity) (3,) carried to ``now`` (monotonic s) by the estimator,
        each new sample ``st`` fused at its own time: its arrival less its own latency
        (its time_boot_ms placed by TIMESYNC), else less the median latency (0 before
        one is known). A sample repeated unchanged (a fix held between two, re-sent at
        the stream's rate) is no new measurement."""
        assert self._est_params is not None
        tel = self.fc.telemetry
        est = self._est
        age = tel.sample_age()
        if age is None:
            age = tel.position_latency() or 0.0
        t_s = tel.pos_time - age
        pos, vel = st[0].reshape(1, 3), st[1].reshape(1, 3)
        raw = (tel.pos_ned, tel.vel_ned)
        if est is None:
            est = self._est = Estimator(1, self._est_params)
            est.reset(pos, vel, t_s)
        elif (tel.pos_seq != self._est_seq or not tel.pos_seq) and raw != self._est_raw:
            t_s = max(t_s, est.t)  # a latency estimate that moved is no step back in time
            est.propagate(vel, t_s)
            est.fuse(pos, t_s)
        self._est_seq, self._est_raw = tel.pos_seq, raw
        p, v = est.predict(max(now, est.t))
        return p[0], v[0]

    def _reference(self, ts: float) -> Reference:
        assert self.show is not None
        cs = self.show.cs
        t = min(max(ts, 0.0), cs.duration)
        if self.show.refs is not None:
            ref = self.show.refs.at(t)
        else:  # same row order as the blocks: this drone, then its neighbours
            full = cs.reference(t)
            idx = [self.show.slot - 1] + [s - 1 for s in self.show.table.slots]
            ref = Reference(
                full.pos[idx], full.vel[idx], full.acc[idx], full.leader_pos,
                full.leader_vel, full.offset[idx], full.offset_vel[idx],
            )  # fmt: skip
        floor = self.cfg.air_floor_m
        # The join is at most air_floor_blend_m wide: above that nothing is floored.
        if ref.pos[:, 2].min(initial=math.inf) >= floor + self.cfg.air_floor_blend_m:
            return ref
        near = ref.pos[:, 2] < floor + self._join_width(ref.vel[:, 2]).max(initial=0.0)
        if near.any():
            ref = self._floored(ref, floor)
        return ref

    def _join_width(self, vz: np.ndarray) -> np.ndarray:
        """Half-width w of the floor join for a plan climbing or sinking at ``vz``: the
        join asks v²/(2w) of the vertical acceleration, at most ``air_floor_accel``."""
        w: np.ndarray = np.clip(
            vz * vz / (2.0 * self.cfg.air_floor_accel), 0.2, self.cfg.air_floor_blend_m
        )
        return w

    def _floored(self, ref: Reference, floor: float) -> Reference:
        """The plan held at the floor while it is below it, joined C¹ and without a step
        in velocity: within ±w of the floor the height is floor + (z − floor + w)²/(4w),
        so the drone leaves the floor before the plan reaches it and meets it at
        floor + w with the plan's own climb rate (a hard clamp hovered still, then
        lagged a plan climbing through at 2.6 m/s by 57 cm and overshot by 48 cm)."""
        pos = ref.pos.copy()
        vel = ref.vel.copy()
        z, vz = pos[:, 2], vel[:, 2]
        w = self._join_width(vz)
        low = z < floor - w
        mid = ~low & (z < floor + w)
        u = (z[mid] - floor + w[mid]) / (2.0 * w[mid])  # 0 at floor - w, 1 at floor + w
        pos[mid, 2] = floor + w[mid] * u * u
        vel[mid, 2] = vz[mid] * u
        pos[low, 2] = floor
        vel[low, 2] = 0.0
        return Reference(
            pos, vel, ref.acc, ref.leader_pos, ref.leader_vel, ref.offset, ref.offset_vel
        )

    # ---- start sequence ----------------------------------------------------------------

    async def _start_sequence(self, command_id: str) -> None:
        """Pre-flight, arm and take off to the show's start position before t = 0.

        Runs beside the command loop, so a hold/land/abort/rtl or a failsafe may change
        the phase at any of its awaits: after each it carries on only if this show is
        still loaded and the phase is still the one it left (a cancelled start that had
        already armed is landed, which disarms on the ground)."""
        now = self.mono
        show = self.show
        assert show is not None

        def still(phase: Phase) -> bool:
            return self.show is show and self.life.phase is phase and show.start_utc is not None

        if self.cfg.autopilot_limits == "warn":  # read beside the wait: never delays the start
            self._spawn(self._limits_when_heard(), "limits")
        await self._wait_ready()
        if self.cfg.autopilot_limits != "warn" and still(Phase.PREFLIGHT):
            await self.check_limits()
        # On the ground until arm_lead_s before t = 0: a start far ahead is not spent
        # hovering on the battery.
        while still(Phase.PREFLIGHT):
            ts = self.show_time()
            if ts is None or ts >= -self.cfg.arm_lead_s:
                break
            await asyncio.sleep(min(0.1, -self.cfg.arm_lead_s - ts))
        if not still(Phase.PREFLIGHT):
            return
        problem = self.preflight_problem()
        if problem:
            show.start_utc = None
            self.life.fire(Event.PREFLIGHT_FAILED, now(), problem)
            if self._restore and not self.cfg.exit_when_landed:  # (standalone: at the end)
                self._spawn(self._restore_params(), "restore-params")
            self.stats.failsafes.append(f"preflight: {problem}")
            await self.ground.ack(command_id, False, f"pre-flight failed: {problem}")
            self._start_refused(f"pre-flight failed: {problem}")
            return
        self.life.fire(Event.PREFLIGHT_OK, now(), "checks passed")
        self._log_clock("pre-flight")
        self._design_law()
        armed = await self.fc.arm()
        if not still(Phase.PREFLIGHT):
            if armed:
                log.warning("start cancelled while arming: landing (disarms on the ground)")
                await self.fc.land()
            return
        if not armed:
            show.start_utc = None
            self.life.fire(Event.PREFLIGHT_FAILED, now(), "arming refused")
            await self.ground.ack(command_id, False, "arming refused")
            self._start_refused("arming refused")
            return
        # The last moment on the ground: an arm that took long (its retries, ArduPilot's
        # mode change first) may end past the grace the checks above saw met.
        late = self._too_late(self.show_time())
        if late:
            show.start_utc = None
            self.life.fire(Event.PREFLIGHT_FAILED, now(), late)
            self.stats.failsafes.append(f"start too late: {late}")
            log.warning("armed too late: landing (disarms on the ground)")
            await self.fc.land()
            await self.ground.ack(command_id, False, f"start too late: {late}")
            self._start_refused(f"start too late: {late}")
            return
        self._armed_seen = False  # its heartbeat may say "disarmed" a while yet
        self.life.fire(Event.ARMED, now(), "armed")
        ref0 = self._reference(0.0).pos[0]
        alt = float(max(ref0[2], self.cfg.air_floor_m))
        if not await self.fc.takeoff(alt):
            if still(Phase.ARMED):
                await self._land("takeoff refused")
            return
        # A pilot's stick mode once the takeoff has shown (a pad left in position mode
        # reads "manual" until the autopilot's takeoff mode shows): a pilot took over.
        auto_seen = False

        def piloted() -> bool:
            nonlocal auto_seen
            mode = self.fc.telemetry.mode
            auto_seen = auto_seen or mode in ("takeoff", "guided", "hold")
            return auto_seen and mode == "manual"

        try:
            async with asyncio.timeout(self.cfg.takeoff_timeout_s):
                while still(Phase.ARMED) and not piloted():
                    st = self.own_state()
                    if st is not None and st[0][2] >= alt - 0.3:
                        break
                    await asyncio.sleep(0.05)
        except TimeoutError:
            if self.fc.telemetry.mode != "manual":
                await self._land("takeoff timeout")
                return
        if still(Phase.ARMED) and (piloted() or self.fc.telemetry.mode == "manual"):
            self._pilot_took_over(now())
            return
        if not still(Phase.ARMED):
            return  # landed, held or sent home meanwhile: that command flies it now
        self.life.fire(Event.AT_START, now(), f"airborne at {alt:.1f} m")
        self._streaming_since = now()
        self._offboard_pending = True

    async def _wait_ready(self) -> None:
        """Wait (at most ``connect_timeout_s``) for the autopilot's heartbeat, its estimate
        (:meth:`not_ready`) and the pre-flight's inputs, saying what it waits for in the
        log every 5 s and in the status (``readiness``). At the deadline the pre-flight
        checks name what is missing."""
        t0 = self.mono()
        said = t0 - 3.0  # the first line after 2 s of waiting, then every 5 s
        try:
            async with asyncio.timeout(self.cfg.connect_timeout_s):
                while True:
                    why = self.not_ready()
                    if not why and self._preflight_inputs():
                        break
                    why = why or self._missing_input()
                    now = self.mono()
                    self.readiness = f"waiting for the autopilot's {why}, {now - t0:.0f} s"
                    if now - said >= 5.0:
                        said = now
                        log.info("%s", self.readiness)
                    await asyncio.sleep(0.05)
        except TimeoutError:
            pass
        if self.mono() - t0 >= 1.0 and not self.not_ready():
            log.info("autopilot ready after %.1f s", self.mono() - t0)
        self.readiness = ""

    def not_ready(self) -> str:
        """What the autopilot's estimate still lacks for a guided start ("": nothing): a
        heartbeat, a GNSS fix (GPS_RAW_INT), an estimator using it (ArduPilot
        EKF_STATUS_REPORT / PX4 ESTIMATOR_STATUS: absolute horizontal and vertical
        position, not in constant-position mode), and LOCAL_POSITION_NED arriving. As
        "position: <why>" or "heartbeat: <why>", for the readiness messages."""
        t = self.fc.telemetry
        now = self.mono()
        if not self.fc.link_ok() and now - t.heartbeat_time >= LINK_SILENCE_S:
            return "heartbeat: none heard yet"
        if t.gps_fix is not None and t.gps_fix < 3:
            return f"position: no 3D GNSS fix yet (GPS_RAW_INT fix type {t.gps_fix})"
        flags = t.ekf_flags if t.ekf_flags is not None else t.estimator_flags
        if flags is not None:
            lacks = [what for bit, what in _EKF_NEEDS if not flags & bit]
            lacks += [what for bit, what in _EKF_BAD if flags & bit]
            if lacks:
                src = "EKF_STATUS_REPORT" if t.ekf_flags is not None else "ESTIMATOR_STATUS"
                return (
                    f"position: EKF not using GNSS yet ({src} flags 0x{flags:x}:"
                    f" {', '.join(lacks)})"
                )
        if t.pos_ned is None or not self.fc.link_ok():  # link_ok: position fresh
            return "position: no LOCAL_POSITION_NED from the autopilot yet"
        return ""

    def _missing_input(self) -> str:
        """The pre-flight input still missing, for the readiness messages."""
        t = self.fc.telemetry
        if t.battery is None:
            return "battery: no battery state yet"
        if not t.gps_ok:
            return "position: GNSS not healthy yet (SYS_STATUS)"
        return "clock: no SYSTEM_TIME yet"

    # ---- the autopilot's limits --------------------------------------------------------

    def _design_law(self) -> None:
        """Rebuild this drone's law for the autopilot flown (``design_law``): gains from
        the parameter set read at pre-flight and the measured position latency
        (shared.control.design). An autopilot that answered no parameter is flown at its
        flavour's stock values; the show's own gain overrides still win."""
        show = self.show
        kind = {Flavour.ARDUPILOT: "arducopter", Flavour.PX4: "px4"}.get(self.fc.flavour)  # type: ignore[arg-type]
        if not self.cfg.design_law or show is None or kind is None:
            return
        if self.cfg.controller not in ("smdo-dsc", "dsc"):
            return  # the baselines have no gains to design
        params = AutopilotParams.from_params(self.autopilot_params, kind)
        latency = self.fc.telemetry.position_latency() or 0.0
        noise = EKF_VEL_NOISE
        if self._est_params is not None:
            # the estimate is current at the loop time; its velocity as noisy as the spec's
            latency, noise = 0.0, self._sensor.vel_white
        gains = autopilot_gains(
            params, delay_s=latency, control_period_s=1.0 / self.cfg.rate, vel_noise_mps=noise
        ).with_overrides(show.cs.show.controller)
        show.controller = make_controller(self.cfg.controller, 1, gains, show.limits)
        log.info(
            "law designed for %s: k1 %.2f /s (z %.2f), lag %.2f s (z %.2f), "
            "accel %.2f/%.2f m/s², jerk %.1f/%.1f m/s³, latency %.0f ms",
            kind, gains.k1, gains.k1 if gains.k1_z is None else gains.k1_z, gains.tau_v,
            gains.tau_gamma, gains.accel_xy, gains.accel_z,
            gains.jerk_xy, gains.jerk_z, latency * 1000,
        )  # fmt: skip

    def show_needs(self) -> dict[str, tuple[float, float]]:
        """Per limit kind (see ``autopilot_limits``): (what this slot's plan itself
        reaches, the show's limit) [m/s, m/s²], the plan sampled every 0.1 s. The
        controller's commands are saturated at the show's limits, so an autopilot that
        allows less clips the law's corrections; one that allows less than the plan
        cannot fly it."""
        show = self.show
        assert show is not None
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

    async def check_limits(self) -> None:
        """Read the autopilot's guided/offboard limits (``LIMIT_PARAMS``) into
        ``autopilot_limits`` and compare them with the show's (:meth:`show_needs`).
        A limit below the show's is logged; with ``autopilot_limits`` "set" it is raised
        to the show's (logged, the old value restored after the show); with "check" a
        limit below what the plan itself needs refuses the start (``preflight_problem``
        names the parameter, its value and what the show needs). An autopilot that
        does not answer a parameter is not held to it."""
        self._limits_problem = ""
        read = getattr(self.fc, "read_params", None)
        table = LIMIT_PARAMS.get(self.fc.flavour) if self.fc.flavour is not None else None
        if read is None or table is None or self.show is None or not self.fc.link_ok():
            return
        names = list(dict.fromkeys([*table, *DESIGN_PARAMS.get(self.fc.flavour, ())]))
        try:
            async with asyncio.timeout(10.0):
                got: dict[str, float] = await read(names)
        except TimeoutError:
            got = {}
        self.autopilot_params = dict(got)
        self.autopilot_limits = {}
        for name, value in got.items():
            if name not in table:
                continue
            kind, scale = table[name]
            for k in ("accel_up", "accel_down") if kind == "accel_z" else (kind,):
                self.autopilot_limits[k] = value * scale
        missing = [n for n in table if n not in got]
        if missing:
            log.info("autopilot limits not reported (not checked): %s", ", ".join(missing))
        needs = self.show_needs()
        flavour = self.fc.flavour
        applied = APPLIED_LIMITS[flavour] if flavour is not None else frozenset()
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
            if self.cfg.autopilot_limits == "set":
                setp = getattr(self.fc, "set_param", None)
                new = limit / scale
                if setp is not None and await setp(name, new):
                    self._restore.setdefault(name, value)
                    self.autopilot_params[name] = new
                    for k in kinds:
                        self.autopilot_limits[k] = limit
                    log.warning("autopilot limit set for the show: %s -> %g", said, new)
                    continue
                refuse.append(f"{said}; setting it to {new:g} was refused")
            elif plan > have and self.cfg.autopilot_limits == "check":
                refuse.append(
                    f"{said}; set {name} to at least {plan / scale:.3g} on the autopilot"
                    " or run with --set-limits (raised for the flight, restored after)"
                )
            else:
                log.warning("autopilot limit below the show's (commands clipped): %s", said)
        if refuse:
            self._limits_problem = "autopilot limit below the show: " + "; ".join(refuse)
        log.info(
            "autopilot limits: %s",
            ", ".join(f"{k} {v:.2f}" for k, v in sorted(self.autopilot_limits.items())) or "none",
        )

    async def _limits_when_heard(self) -> None:
        """:meth:`check_limits` once the autopilot is heard (at most ``connect_timeout_s``)."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(self.cfg.connect_timeout_s):
                while not self.fc.link_ok():  # noqa: ASYNC110  # telemetry poll
                    await asyncio.sleep(0.1)
                await self.check_limits()

    async def _restore_params(self) -> None:
        """Put back the parameters set for the show (logged; a refusal is reported)."""
        setp = getattr(self.fc, "set_param", None)
        pending, self._restore = self._restore, {}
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

    def _start_refused(self, why: str) -> None:
        if self.cfg.exit_when_landed:
            log.error("start refused: %s", why)
            self._flag(f"start refused: {why}")
            self._done.set()

    def _preflight_inputs(self) -> bool:
        t = self.fc.telemetry
        need_time = self.cfg.max_clock_offset_s < math.inf and t.fc_unix is None
        return t.pos_ned is not None and t.battery is not None and t.gps_ok and not need_time

    def preflight_problem(self) -> str:
        """What stops this vehicle from starting its show now (\"\" when nothing does)."""
        t = self.fc.telemetry
        if not self.fc.link_ok():
            why = self.not_ready()
            if why.startswith("heartbeat:") or not why:
                return "no flight-controller link"
            return f"autopilot not ready: no {why}"
        why = self.not_ready()
        if why:
            return f"autopilot not ready: {why.split(': ', 1)[-1]}"
        if self._limits_problem:
            return self._limits_problem
        if not t.gps_ok:
            fix = f", GPS_RAW_INT fix type {t.gps_fix}" if t.gps_fix is not None else ""
            return f"no position fix (SYS_STATUS: GNSS not healthy{fix})"
        if t.battery is not None and t.battery < self.cfg.low_battery + 0.1:
            return f"battery {t.battery:.0%} too low to start"
        if t.pos_ned is None:
            return "not at the planned home (no local position)"
        moved = math.hypot(t.pos_ned[0], t.pos_ned[1])
        if moved > self.cfg.home_tolerance_m:
            return (
                f"not at the planned home: {moved:.1f} m from where the autopilot's local"
                f" position starts (at most {self.cfg.home_tolerance_m:g} m)"
            )
        off_home = self._distance_from_home()
        if off_home is not None and off_home > self.cfg.home_tolerance_m:
            assert self.show is not None
            return (
                f"{off_home:.1f} m from slot {self.show.slot}'s planned home"
                f" (fix placed through the show's origin; at most {self.cfg.home_tolerance_m} m)"
            )
        est = t.clock_estimate()
        off = None if est is None else est.offset
        if self.cfg.clock_source == "system" and est is not None and off is not None:
            lim = self.cfg.max_clock_offset_s
            lag = self._clock_lag_allowed()
            how = (
                f" (± {est.uncertainty * 1000:.0f} ms, by TIMESYNC)"
                if est.source == "timesync"
                else ""
            )
            if off > lim + lag:
                allowed = (
                    f" ({lim * 1000:.0f} + {lag * 1000:.0f} ms GNSS-time lag of {self.fc.flavour})"
                )
                return (
                    f"clock not synced: offset {off * 1000:.0f} ms{how} >"
                    f" {(lim + lag) * 1000:.0f} ms" + (allowed if lag else "")
                )
            if off < -lim:
                return f"clock not synced: offset {off * 1000:.0f} ms{how} < {-lim * 1000:.0f} ms"
        if off is None and self.cfg.max_clock_offset_s < math.inf:
            return "clock not synced: no SYSTEM_TIME from the autopilot"
        # Taking off later would meet the formation mid-show, across its paths.
        return self._too_late(self.show_time())

    def _distance_from_home(self) -> float | None:
        """Horizontal distance [m] of the autopilot's geodetic fix from this slot's home,
        where the show has an origin (else None: a local-frame show trusts the pad).
        The local position alone cannot tell: it is relative to where the autopilot
        booted, so a drone on the wrong pad reads 0 there."""
        show = self.show
        geo = self.fc.telemetry.geodetic()
        origin = show.cs.show.origin if show is not None else None
        if show is None or origin is None or geo is None:
            return None
        here = geodetic_to_local(GeoOrigin(origin.lat, origin.lon, origin.alt_amsl), *geo)
        x, y, _ = show.cs.axes.from_north(here)
        return math.hypot(float(x) - show.home_t[0], float(y) - show.home_t[1])

    # ---- failsafe actions --------------------------------------------------------------

    def _flag(self, reason: str) -> None:
        if reason != self.failsafe:
            log.warning("failsafe: %s", reason)
            self.stats.failsafes.append(reason)
        self.failsafe = reason

    async def _hold(self, reason: str) -> None:
        if self.life.fire(Event.HOLD, self.mono(), reason):
            await self.fc.hold()

    async def _land(self, reason: str) -> None:
        if self.life.fire(Event.LAND, self.mono(), reason) or self.life.phase is Phase.LANDING:
            self._land_asked = self.mono()
            await self.fc.land()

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
            if self._pilot:
                return  # a pilot's mode took over meanwhile: the next tick stands off
            log.warning("%s while entering offboard: sent again", phase)
            if phase is Phase.HOLD:
                await self.fc.hold()
            elif phase is Phase.LANDING:
                await self._land("sent again after entering offboard")
            elif phase is Phase.RTL:
                await self.fc.rtl()
            return
        if not ok:
            log.warning("autopilot refused offboard/guided; retrying")
            self._offboard_pending = True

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
            await self._tick(dt)
            # CPU, not wall time: on a shared board a preempted tick is not a costly one.
            self.loop_stats.cpu(time.thread_time() - cpu0)

    async def _tick(self, dt: float) -> None:
        show = self.show
        now = self.mono()
        phase = self.life.phase
        fc_ok = self.fc.link_ok()
        if show is None:
            return
        ts = self.show_time()
        # Touchdown after a landing of any kind.
        tel = self.fc.telemetry
        if phase in (Phase.LANDING, Phase.RTL, Phase.HOLD) and not tel.armed and self._on_ground():
            why = "landed and disarmed"
            if tel.landed is None:
                why = "disarmed, low and still (no landed state from the autopilot)"
            self.life.fire(Event.TOUCHDOWN, now, why)
            self._est = None  # the next flight starts its estimate afresh
            if self._restore and not self.cfg.exit_when_landed:
                self._spawn(self._restore_params(), "restore-params")
            if self.cfg.exit_when_landed:
                self._done.set()
            return
        if self._land_at is not None and now >= self._land_at and not self._pilot:
            self._land_at = None
            await self._land(self.failsafe or "hold then land")
        # FC link loss and recovery.
        if not fc_ok:
            if self._fc_was_ok and self.life.flying:
                self._flag("flight-controller link lost")
            self._fc_was_ok = False
            return
        first, self._fc_up_once = not self._fc_up_once, True
        if not self._fc_was_ok:
            self._fc_was_ok = True
            if first:  # the first link at start-up is no recovery
                log.info("flight-controller link up")
            # A recovery is logged below once its re-handshake is done (fc.handshakes
            # counts it): here the handshake has not run yet.
            if self.failsafe == "flight-controller link lost":
                self.failsafe = ""
            if tel.mode == "rtl" and self.life.flying:
                # Returning home (commanded before the loss, or its own failsafe): follow
                # it. Taken as a land, the landing phase's re-sent NAV_LAND would turn
                # the return into a landing where the drone happens to be.
                self.life.fire(Event.RTL, now, "autopilot in rtl after link loss")
            elif tel.mode == "land" and self.life.flying:
                self.life.fire(Event.LAND, now, f"autopilot in {tel.mode} after link loss")
            elif phase in (Phase.TAKEOFF, Phase.SHOW) and tel.mode != "manual":
                self._offboard_pending = True  # (a pilot's mode: taken over, below)
        hs = self.fc.handshakes
        if hs != self._handshakes_seen:
            if self._handshakes_seen:  # the first handshake is the link coming up
                log.info("flight-controller link back (handshake %d)", hs)
            self._handshakes_seen = hs
        if tel.mode == "manual" and not self._pilot and self.life.phase in _PILOT_WATCH:
            self._pilot_took_over(now)
            return
        if self.life.phase in (Phase.ARMED, Phase.TAKEOFF, Phase.SHOW):
            if tel.armed:
                self._armed_seen = True
            elif self._armed_seen:
                self._disarmed(now)
                return
        if phase is Phase.LANDING:
            asked = self._land_asked
            if (
                tel.mode != "land"
                and not tel.landed
                and (asked is None or now - asked >= self.cfg.land_retry_s)
            ):
                # The autopilot is not landing (the command's acks lost, or it was
                # refused): ask again rather than hover until its battery failsafe.
                log.warning("autopilot in %r, not landing: land again", tel.mode)
                self._land_asked = now
                self._spawn(self.fc.land(), "land")
            return
        if phase in (Phase.ARMED, Phase.HOLD, Phase.RTL) or (
            phase in (Phase.TAKEOFF, Phase.SHOW) and ts is None
        ):
            # Not tracking the show, but in the air (or about to be): the battery and
            # the ground link are still watched (not under a pilot: the pilot flies it).
            if self._pilot:
                return
            if not self._low_battery() and phase is not Phase.RTL:
                await self._ground_link_check(now)
            return
        if phase not in (Phase.TAKEOFF, Phase.SHOW) or ts is None:
            return
        if phase is Phase.TAKEOFF and ts >= 0.0:
            self.life.fire(Event.AT_START, now, "t = 0")
            self._log_clock("show start")
            phase = Phase.SHOW
        if phase is Phase.SHOW and ts >= show.cs.duration:
            self.life.fire(Event.SHOW_END, now, "show over")
            self._land_asked = now
            self._spawn(self.fc.land(), "land")
            return
        if self._est_params is None and tel.pos_seq and tel.pos_seq == self._seen_seq:
            return  # nothing new measured: checks and control wait for the next sample
        st = self.own_state()
        if st is None:
            return
        if self._est_params is not None:
            st = self._estimate(st, now)
        await self._failsafes(st, ts, now)
        if self.life.phase not in (Phase.TAKEOFF, Phase.SHOW):
            return
        self._command(st, ts, dt, now)
        if self._offboard_pending and self._streaming_since is not None:
            self._offboard_pending = False
            self._spawn(self._enter_offboard(), "offboard")

    async def _failsafes(self, st: tuple[np.ndarray, np.ndarray], ts: float, now: float) -> None:
        assert self.show is not None
        if self._low_battery():
            return
        breach = predicted_breach(
            st[0], st[1], self.cfg.breach_horizon_s, self.show.cs.show, self.show.fence
        )
        if breach:
            self._flag(breach)
            self._land_at = now + self.cfg.hold_then_land_s
            await self._hold(breach)
            return
        await self._ground_link_check(now)

    def _low_battery(self) -> bool:
        """Land on a low battery (any flying phase but landing); True when it did."""
        tel = self.fc.telemetry
        if tel.battery is None or tel.battery >= self.cfg.low_battery:
            return False
        self._flag(f"low battery {tel.battery:.0%}")
        self._land_in_tick("low battery")
        return True

    def _land_in_tick(self, reason: str) -> None:
        """A failsafe's land from the control tick. The phase changes now, not when a
        spawned task gets to run: one land however many ticks follow back to back, and no
        setpoint after it on this tick. Only the autopilot command is spawned."""
        now = self.mono()
        if self.life.fire(Event.LAND, now, reason):
            self._land_asked = now
            self._spawn(self.fc.land(), "land")

    def _on_ground(self) -> bool:
        """The autopilot's landed state; without one (no EXTENDED_SYS_STATE), disarmed
        within ``ground_alt_m`` of home and slower than ``ground_speed``."""
        tel = self.fc.telemetry
        if tel.landed is not None:
            return tel.landed
        if tel.armed or tel.pos_ned is None or tel.vel_ned is None:
            return False
        return (
            abs(tel.pos_ned[2]) < self.cfg.ground_alt_m
            and math.hypot(*tel.vel_ned) < self.cfg.ground_speed
        )

    def _pilot_took_over(self, now: float) -> None:
        """The autopilot is in a pilot's stick mode (position, altitude, stabilised, …),
        which neither the agent nor an autopilot failsafe selects: a pilot took the
        vehicle over (a GCS mode change, the RC mode switch). The agent had gone on
        streaming ignored setpoints, then sent its show-end NAV_LAND (or, landing, its
        land again every 3 s) and pulled the vehicle out of the pilot's hands. Now it
        stands off: no setpoint or command, the failsafe reported, landed once the
        vehicle is on the ground and disarmed. A GCS hold / land / RTL is obeyed again."""
        phase = self.life.phase
        reason = f"pilot took control in {phase} (autopilot in a manual mode): agent stands off"
        self._flag(reason)
        self._pilot = True
        self._land_at = None
        self._offboard_pending = False
        self._streaming_since = None
        if phase is not Phase.HOLD:
            self.life.fire(Event.HOLD, now, reason)  # the phase only: nothing is sent

    def _disarmed(self, now: float) -> None:
        """The vehicle disarmed while the agent flew it (the autopilot's auto-disarm, a
        crash, the pilot's kill switch): stop commanding, report, end as landed."""
        phase = self.life.phase
        where = "on the ground" if self._on_ground() else "in the air"
        reason = f"disarmed in {phase}, {where} (not commanded)"
        self._flag(reason)
        self._land_at = None
        self._offboard_pending = False
        self._streaming_since = None
        self.life.fire(Event.DISARMED, now, reason)
        if self.cfg.exit_when_landed:
            self._done.set()

    async def _ground_link_check(self, now: float) -> None:
        """The lost-GCS policy (``gcs_policy``) once the link is down ``gcs_timeout_s``."""
        if not self.ground.connected:
            self._gcs_lost_at = self._gcs_lost_at or now
            if (
                now - self._gcs_lost_at > self.cfg.gcs_timeout_s
                and self.cfg.gcs_policy != "continue"
            ):
                self._flag("ground link lost")
                if self.cfg.gcs_policy == "hold":
                    if self.life.phase is not Phase.HOLD:  # once, not a mode command per tick
                        await self._hold("ground link lost")
                else:
                    self._land_in_tick("ground link lost")
        else:
            self._gcs_lost_at = None

    def _sample_dt(self, dt_loop: float) -> float | None:
        """The time the controller integrates over, or None when it has seen this sample.

        The observers must see each position sample once, with its own time: the
        autopilot streams at its own rate (a 25 Hz SITL under a 50 Hz loop), and a
        repeated sample fed as new reads as a stop followed by a jump. Back ends that
        do not count samples (``pos_seq`` 0) step every tick with the loop's dt."""
        tel = self.fc.telemetry
        seq = tel.pos_seq
        if seq == 0:
            return dt_loop
        if seq == self._seen_seq:
            return None
        stamp, prev = tel.pos_stamp, self._seen_stamp
        first = self._seen_seq == 0
        prev_time = self._seen_time
        self._seen_seq, self._seen_stamp, self._seen_time = seq, stamp, tel.pos_time
        period = 1.0 / self.cfg.rate
        if first:
            return period
        d = stamp - prev if stamp is not None and prev is not None else -1.0
        if d <= 0.0:  # no sample times, or the autopilot rebooted: the arrival times
            d = tel.pos_time - prev_time
        return min(max(d, 0.001), 5 * period)

    def _command(self, st: tuple[np.ndarray, np.ndarray], ts: float, dt: float, now: float) -> None:
        show = self.show
        assert show is not None
        assert self.nlink is not None
        tel = self.fc.telemetry
        if self._est is None:
            dt_s = self._sample_dt(dt)
            if dt_s is None:
                return  # nothing new measured: the last setpoint stands
            dt = dt_s
            if tel.pos_seq:
                # Compare the sample with the plan at the time it was taken.
                ts -= min(max(now - tel.pos_time, 0.0), 0.2)
        pos, vel = st
        ref = self._reference(ts)
        row = 0  # the reference holds this drone's row first (see _load)
        r = slice(row, row + 1)
        own_ref = Reference(
            ref.pos[r], ref.vel[r], ref.acc[r], ref.leader_pos, ref.leader_vel,
            ref.offset[r], ref.offset_vel[r],
        )  # fmt: skip
        nb = show.table.inputs(ref, now, show.nbr_rows, at=ts)
        state = FleetState(pos.reshape(1, 3), vel.reshape(1, 3), np.array([bool(tel.landed)]))
        cmd = show.controller.step(state, own_ref, nb, dt)
        v = cmd.velocity()[0]  # every controller saturates its command (shared/control)
        vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(vz)):
            v = np.zeros(3)
            vx = vy = vz = 0.0
        self._send(cmd, show, (vx, vy, vz))
        self.stats.setpoints += 1
        rgb = show.lights.due(ts, now) if show.lights is not None else None
        if rgb is not None:
            self.fc.set_led(rgb)
        self.stats.max_setpoint_xy = max(self.stats.max_setpoint_xy, math.hypot(vx, vy))
        px, py, pz = pos.tolist()
        flags = _FLYING
        if self.life.phase is Phase.SHOW:
            flags = _FLYING_SHOW
            rx, ry, rz = ref.pos[row].tolist()
            self.stats.track_err.append(math.sqrt((px - rx) ** 2 + (py - ry) ** 2 + (pz - rz) ** 2))
        vn, ve, vu = vel.tolist()
        self.nlink.send_state(self.cfg.sysid, ts, (px, py, pz), (vn, ve, vu), flags)
        self.stats.ticks += 1
        if self._log is not None:
            alive = int(np.count_nonzero(nb.weight))
            self._log.row(
                ts,
                str(self.life.phase),
                pos,
                vel,
                alive,
                show.controller.estimates[0],
                v,
                self.loop_stats.last_jitter,
                self.clock_offset(),
            )

    def _send(self, cmd: Command, show: LoadedShow, v: tuple[float, float, float]) -> None:
        """The command as a setpoint: velocity alone, velocity + acceleration feed-forward
        (``cmd.accel``), or position + velocity + acceleration (``cmd.position``), each
        turned from the show frame to the autopilot's north-aligned NED by the show's
        axes. A position is also moved to the autopilot's LOCAL_NED origin: own_state()
        reads p_show = home + from_ned(p_ned), home being this slot's planned ground home
        (z = 0) and the autopilot's origin where it booted on that pad, so
        p_ned = to_ned(p_show − home). A non-finite acceleration or position is dropped
        (the velocity alone is sent)."""
        axes = show.cs.axes
        vel = axes.to_ned(v)
        acc, pos = cmd.accel, cmd.position
        if acc is None and pos is None:
            self.fc.send_velocity(vel, 0.0)
            return
        a_ned = p_ned = None
        if acc is not None:
            ax, ay, az = float(acc[0, 0]), float(acc[0, 1]), float(acc[0, 2])
            if math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az):
                a_ned = axes.to_ned((ax, ay, az))
        if pos is not None:
            h = show.home_t
            px, py, pz = float(pos[0, 0]) - h[0], float(pos[0, 1]) - h[1], float(pos[0, 2]) - h[2]
            if math.isfinite(px) and math.isfinite(py) and math.isfinite(pz):
                p_ned = axes.to_ned((px, py, pz))
        if a_ned is None and p_ned is None:
            self.fc.send_velocity(vel, 0.0)
            return
        self.fc.send_setpoint(vel, 0.0, a_ned, p_ned)

    # ---- status ------------------------------------------------------------------------

    def status(self) -> AgentStatus:
        st = self.own_state()
        tel = self.fc.telemetry
        alive = 0
        if self.show is not None:
            alive = sum(self.show.table.alive(self.mono()))
        return AgentStatus(
            sysid=self.cfg.sysid,
            slot=self.show.slot if self.show else None,
            phase=str(self.life.phase),
            show_time=self.show_time(),
            pos=tuple(float(x) for x in st[0]) if st else None,  # type: ignore[arg-type]
            vel=tuple(float(x) for x in st[1]) if st else None,  # type: ignore[arg-type]
            battery=tel.battery,
            armed=tel.armed,
            fc_link=self.fc.link_ok(),
            clock_offset_s=self.clock_offset(),
            neighbours_alive=alive,
            failsafe=self.failsafe,
            loop_jitter_p99_ms=self.loop_stats.p99_ms(),
            led=tel.led_rgb if tel.led_rgb is not None else self._led_sent(),
            geo=tel.geodetic(),
            extra=self._preflight_report()
            | self._link_report()
            | self._ready_report()
            | {"clock_lag_allowed_ms": self._clock_lag_allowed() * 1000.0},
        )

    def _preflight_report(self) -> dict[str, object]:
        """What the GCS gates a start on: this agent's own pre-flight result, while a show
        is loaded and not started (elsewhere the question does not arise)."""
        if self.show is None or self.life.phase is not Phase.LOADED:
            return {"preflight_ok": False}
        problem = self.preflight_problem()
        return {"preflight_ok": not problem, "preflight": problem}

    def _ready_report(self) -> dict[str, object]:
        """What the start waits for (``readiness``, while it waits) and the autopilot's
        limits read at pre-flight (``autopilot_limits``, SI, once read)."""
        out: dict[str, object] = {}
        if self.readiness:
            out["readiness"] = self.readiness
        if self.autopilot_limits:
            out["autopilot_limits"] = dict(self.autopilot_limits)
        return out

    def _link_report(self) -> dict[str, object]:
        """The neighbour links: ``link_quality`` (0..1, the fraction of the packets the
        neighbours sent that arrived over the last few seconds; absent before any was
        heard) and ``neighbour_rejected`` (packets refused so far, per reason)."""
        out: dict[str, object] = {}
        if self.show is None or self.nlink is None:
            return out
        q = self.nlink.link_quality(self.mono())
        if q is not None:
            out["link_quality"] = q
        out["neighbour_rejected"] = dict(self.show.table.rejected)
        return out

    def _log_rejected(self) -> None:
        """Neighbour packets refused since the last line, at most every REJECTED_LOG_S."""
        if self.show is None:
            return
        now = self.mono()
        rej = self.show.table.rejected
        if now - self._rejected_log_at < REJECTED_LOG_S or rej == self._rejected_logged:
            return
        new = {k: d for k, n in rej.items() if (d := n - self._rejected_logged.get(k, 0)) > 0}
        self._rejected_logged = dict(rej)
        if new:  # (a new show's table starts its counts afresh)
            log.warning("neighbour packets rejected: %s", _counts(new))
            self._rejected_log_at = now

    def _led_sent(self) -> tuple[int, int, int] | None:
        """The LED colour last commanded (the vehicle's own report is preferred)."""
        lights = self.show.lights if self.show is not None else None
        return lights.last if lights is not None else None

    async def _status_loop(self) -> None:
        while True:
            await self.ground.publish_state(self.status())
            self._log_rejected()
            await asyncio.sleep(0.5)


def _counts(by_reason: dict[str, int]) -> str:
    """``{"tag": 3, "another run": 1}`` → ``"3 tag, 1 another run"``."""
    return ", ".join(f"{n} {why}" for why, n in sorted(by_reason.items()))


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
