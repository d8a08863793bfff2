"""The agent as a sans-io core: commands and telemetry in, typed actions out.

>>> core = AgentCore(cfg)
>>> detail, actions = core.on_command(LoadShow(...), inputs)
>>> actions = core.step(inputs, dt)        # one control tick

No socket, clock or task inside: the caller passes the time (:class:`Inputs`) and
carries out the :mod:`companion.actions` returned (the runner, :mod:`companion.agent`).
The phases are :mod:`companion.lifecycle`'s table; the failsafes are
:mod:`companion.failsafes`' predicates.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from companion import actions as act
from companion import failsafes as fs
from companion.actions import Action
from companion.agent_config import AgentConfig
from companion.autopilot import Telemetry
from companion.ground_link import Abort, Hold, Land, LoadShow, Rtl, StartAt
from companion.lifecycle import Event, Lifecycle, Phase
from companion.measure import OwnEstimate, SampleTimes
from companion.preflight import Inputs, preflight_inputs, preflight_problem, too_late
from companion.show_slot import LoadedShow, load_slot
from shared.control.estimator import EstimatorParams
from shared.control.types import FleetState, Reference
from shared.errors import ConfigError, Refusal
from shared.fleet_protocol import START_CANCELLED
from shared.neighbour_packet import StateFlags
from shared.sensors import parse_sensor

__all__ = ["AgentCore", "AgentStats"]

log = logging.getLogger("skyform.agent")
_FLYING = StateFlags.ARMED | StateFlags.AIRBORNE
_FLYING_SHOW = _FLYING | StateFlags.IN_SHOW
_TRACKING = (Phase.TAKEOFF, Phase.SHOW)


@dataclass
class AgentStats:
    ticks: int = 0
    setpoints: int = 0
    track_err: list[float] = field(default_factory=list)  # [m], one per show tick
    max_setpoint_xy: float = 0.0  # [m/s]
    failsafes: list[str] = field(default_factory=list)


class AgentCore:
    """One drone's show: lifecycle, failsafes and the control step, sans-io."""

    def __init__(self, config: AgentConfig) -> None:
        if not 1 <= config.sysid <= 255:
            raise ConfigError("bad --sysid", where=str(config.sysid), why="1..255")
        if not 1.0 <= config.rate <= 400.0:
            raise ConfigError("bad --rate", where=str(config.rate), why="1..400 Hz")
        self.cfg = config
        self.life = Lifecycle()
        self.stats = AgentStats()
        self.show: LoadedShow | None = None
        self.failsafe = ""  # the failsafe last tripped ("" when none)
        # A pilot took the vehicle over (the autopilot in a stick mode): nothing more is
        # sent (no setpoint, land, hold or offboard) until the GCS commands it.
        self.piloted = False
        self.limits_problem = ""  # the autopilot limits check's refusal (companion.limits)
        self.sensor = parse_sensor(config.sensor)
        self.est_params = EstimatorParams.for_sensor(self.sensor, 1.0 / config.rate)
        self._est = None if self.est_params is None else OwnEstimate(self.est_params)
        self._samples = SampleTimes(config.rate)
        self._streaming_since: float | None = None
        self._offboard_pending = False
        self._fc_was_ok = True
        self._fc_up_once = False  # the link has been up since the agent started
        self._handshakes_seen = 0
        self._gcs_lost_at: float | None = None
        self._land_at: float | None = None  # a hold's land is due (monotonic s)
        self._land_asked: float | None = None  # when a land was last sent (monotonic s)
        self._armed_seen = False  # the autopilot reported armed since this flight's arm

    def show_time(self, show_clock: float) -> float | None:
        """Show time [s] at ``show_clock`` (UTC on the show's clock); None before a start."""
        if self.show is None or self.show.start_utc is None:
            return None
        return show_clock - self.show.start_utc

    def own_state(self, tel: Telemetry) -> tuple[np.ndarray, np.ndarray] | None:
        """Own position and velocity, local frame (3,) [m, m/s] (None: no show or fix)."""
        return None if self.show is None else self.show.own_state(tel)

    def reference(self, ts: float) -> Reference:
        """This drone's reference (row 0) and its neighbours' (rows 1..K) at show time
        ``ts`` [s], held above the air floor."""
        assert self.show is not None
        c = self.cfg
        return self.show.reference(ts, c.air_floor_m, c.air_floor_blend_m, c.air_floor_accel)

    def preflight_problem(self, inp: Inputs) -> str:
        """What stops this vehicle from starting its show now ("" when nothing does)."""
        ts = self.show_time(inp.show_clock)
        return preflight_problem(inp.fc, inp.now, self.cfg, self.show, ts, self.limits_problem)

    def load(self, cmd: LoadShow, now: float) -> LoadedShow:
        """Load ``cmd``'s show for its slot (refused in flight or mid-start)."""
        if self.life.phase not in (Phase.IDLE, Phase.LOADED, Phase.LANDED):
            # In flight, or between start and take-off: the start sequence flies the show
            # it was started with; a new one must wait until this one is cancelled or over.
            raise Refusal("cannot load a show now", where=str(self.life.phase))
        c = self.cfg
        noisy = self.sensor if self.est_params is not None else None
        self.show = load_slot(
            cmd.show_json, cmd.slot, cmd.neighbour_key, cmd.show_id, controller=c.controller,
            rate=c.rate, reference_block=c.reference_block, sensor=noisy,
        )  # fmt: skip
        if self._est is not None:
            self._est.reset()
        self.life.fire(Event.LOAD, now, f"{self.show.cs.show.name!r} slot {cmd.slot}")
        return self.show

    def on_command(self, cmd: object, inp: Inputs) -> tuple[str, list[Action]]:
        """A ground command: the acknowledgement's detail and what to do. Raises a
        :class:`~shared.errors.SkyformError` (a refusal) with the reason to ack."""
        now = inp.now
        if isinstance(cmd, LoadShow):
            self.load(cmd, now)
            return f"slot {cmd.slot} loaded", []
        if isinstance(cmd, StartAt):
            return self._start(cmd, inp)
        if not isinstance(cmd, Hold | Land | Abort | Rtl):
            return str(self.life.phase), []
        if self.life.phase is Phase.PREFLIGHT:
            # Not yet armed (or arming): any of these means "do not go". The start
            # sequence sees the phase change after each of its awaits and stands down.
            assert self.show is not None
            self.show.start_utc = None
            self.life.fire(Event.ABORT, now, f"{START_CANCELLED} ({type(cmd).__name__.lower()})")
            return START_CANCELLED, []
        self.piloted = False  # the operator's own command: the agent flies it again
        acts: list[Action] = []
        if isinstance(cmd, Hold):
            acts = self.hold("commanded", now)
        elif isinstance(cmd, Land | Abort):
            acts = self.land("commanded" if isinstance(cmd, Land) else "abort", now)
        elif self.life.fire(Event.RTL, now, "commanded"):
            acts = [act.FlightCommand("rtl")]
        return str(self.life.phase), acts

    def _start(self, cmd: StartAt, inp: Inputs) -> tuple[str, list[Action]]:
        if self.show is None or self.life.phase is not Phase.LOADED:
            raise Refusal("cannot start", where=str(self.life.phase), why="load a show first")
        late = too_late(inp.show_clock - cmd.utc, self.cfg.late_start_s)
        if late:
            raise Refusal("start too late", why=late)
        lead = cmd.utc - inp.show_clock
        if lead > self.cfg.max_start_ahead_s:
            raise Refusal(
                "start too far ahead",
                where=f"in {lead:.4g} s",
                why=f"at most {self.cfg.max_start_ahead_s:g} s",
            )
        self.show.start_utc = cmd.utc
        if preflight_inputs(inp.fc.tel, self.cfg):  # else the sequence waits, then checks
            problem = self.preflight_problem(inp)
            if problem:
                self.show.start_utc = None
                raise Refusal("pre-flight failed", where=str(self.life.phase), why=problem)
        self.life.fire(Event.START, inp.now, f"start at {cmd.utc:.3f}")
        return "starting", [act.BindRun(cmd.utc), act.BeginStart(cmd.command_id)]

    def flag(self, reason: str) -> None:
        """Report failsafe ``reason`` (logged and counted once while it stands)."""
        if reason != self.failsafe:
            log.warning("failsafe: %s", reason)
            self.stats.failsafes.append(reason)
        self.failsafe = reason

    def hold(self, reason: str, now: float) -> list[Action]:
        return [act.FlightCommand("hold")] if self.life.fire(Event.HOLD, now, reason) else []

    def land(self, reason: str, now: float) -> list[Action]:
        """Land (or land again, already landing): the phase changes now, so that one land
        is sent however many ticks follow back to back, and no setpoint after it."""
        if self.life.fire(Event.LAND, now, reason) or self.life.phase is Phase.LANDING:
            self._land_asked = now
            return [act.FlightCommand("land")]
        return []

    def armed(self, now: float) -> None:
        """The start sequence armed the vehicle."""
        self._armed_seen = False  # its heartbeat may say "disarmed" a while yet
        self.life.fire(Event.ARMED, now, "armed")

    def airborne(self, alt: float, now: float) -> None:
        """The take-off reached ``alt`` [m]: stream setpoints, then enter offboard."""
        self.life.fire(Event.AT_START, now, f"airborne at {alt:.1f} m")
        self._streaming_since = now
        self._offboard_pending = True

    def offboard_refused(self) -> None:
        self._offboard_pending = True

    def stand_off(self, trip: fs.Trip, now: float) -> None:
        """A pilot took the vehicle over: report, send nothing until the GCS commands."""
        self.flag(trip.reason)
        self.piloted = True
        self._land_at = None
        self._offboard_pending = False
        self._streaming_since = None
        if self.life.phase is not Phase.HOLD:
            self.life.fire(Event.HOLD, now, trip.reason)  # the phase only: nothing is sent

    def _respond(self, trip: fs.Trip, now: float) -> list[Action]:
        self.flag(trip.reason)
        r = trip.response
        if r is fs.Response.LAND:
            return self.land(trip.reason, now)
        if r is fs.Response.HOLD_THEN_LAND:
            self._land_at = now + self.cfg.hold_then_land_s
            return self.hold(trip.reason, now)
        if r is fs.Response.HOLD:
            return self.hold(trip.reason, now) if self.life.phase is not Phase.HOLD else []
        if r is fs.Response.STAND_OFF:
            self.stand_off(trip, now)
        elif r is fs.Response.DISARMED:
            self._land_at = None
            self._offboard_pending = False
            self._streaming_since = None
            self.life.fire(Event.DISARMED, now, trip.reason)
            return [act.Finish()] if self.cfg.exit_when_landed else []
        return []

    def _watch(self, now: float, inp: Inputs, *, link: bool) -> list[Action]:
        """The battery, then (``link``) the ground link, each while flying."""
        c = self.cfg
        trip = fs.low_battery(inp.fc.tel, c.low_battery)
        if trip is None and link:
            self._gcs_lost_at = None if inp.gcs_connected else (self._gcs_lost_at or now)
            trip = fs.ground_link_lost(self._gcs_lost_at, now, c.gcs_timeout_s, c.gcs_policy)
        return self._respond(trip, now) if trip is not None else []

    def step(self, inp: Inputs, dt: float) -> list[Action]:
        """One control tick of ``dt`` [s]: the phase's checks, then the law's setpoint."""
        show = self.show
        if show is None:
            return []
        c, now, tel = self.cfg, inp.now, inp.fc.tel
        phase = self.life.phase
        ts = self.show_time(inp.show_clock)
        down = fs.touchdown(phase, tel, c.ground_alt_m, c.ground_speed)
        if down:
            self.life.fire(Event.TOUCHDOWN, now, down)
            if self._est is not None:
                self._est.reset()  # the next flight starts its estimate afresh
            return [act.Finish()] if c.exit_when_landed else [act.RestoreParams()]
        acts: list[Action] = []
        if self._land_at is not None and now >= self._land_at and not self.piloted:
            self._land_at = None
            acts += self.land(self.failsafe or "hold then land", now)
        if not inp.fc.link_ok:
            lost = fs.fc_link_lost(False, self._fc_was_ok, self.life.flying)
            if lost is not None:
                self.flag(lost.reason)
            self._fc_was_ok = False
            return acts
        self._link_up(inp, phase)
        trip = fs.pilot_took_over(tel.mode, self.life.phase, self.piloted)
        if trip is None and self.life.phase in (Phase.ARMED, *_TRACKING):
            self._armed_seen = self._armed_seen or tel.armed
            trip = fs.disarmed_under_us(tel, self.life.phase, self._armed_seen, c.ground_alt_m,
                                        c.ground_speed)  # fmt: skip
        if trip is not None:
            return acts + self._respond(trip, now)
        if phase is Phase.LANDING:
            if fs.land_stalled(tel, self._land_asked, now, c.land_retry_s):
                log.warning("autopilot in %r, not landing: land again", tel.mode)
                self._land_asked = now
                acts.append(act.FlightCommand("land"))
            return acts
        if phase not in _TRACKING or ts is None:
            if phase in (Phase.ARMED, Phase.HOLD, Phase.RTL, *_TRACKING) and not self.piloted:
                # Not tracking the show, but in the air (or about to be): the battery and
                # the ground link are still watched (not under a pilot: the pilot flies it).
                acts += self._watch(now, inp, link=phase is not Phase.RTL)
            return acts
        if phase is Phase.TAKEOFF and ts >= 0.0:
            self.life.fire(Event.AT_START, now, "t = 0")
            acts.append(act.LogClock("show start"))
            phase = Phase.SHOW
        if phase is Phase.SHOW and ts >= show.cs.duration:
            self.life.fire(Event.SHOW_END, now, "show over")
            self._land_asked = now
            return [*acts, act.FlightCommand("land")]
        if self._est is None and tel.pos_seq and tel.pos_seq == self._samples.seen_seq:
            return acts  # nothing new measured: checks and control wait for the next sample
        st = self.own_state(tel)
        if st is None:
            return acts
        if self._est is not None:
            st = self._est.carry(st, tel, now)
        trip = fs.low_battery(tel, c.low_battery) or fs.geofence_or_altitude(
            st[0], st[1], c.breach_horizon_s, show.cs.show, show.fence
        )
        if trip is not None:
            acts += self._respond(trip, now)
        else:
            acts += self._watch(now, inp, link=True)
        if self.life.phase not in _TRACKING:
            return acts
        self._command(st, ts, dt, inp, acts)
        if self._offboard_pending and self._streaming_since is not None:
            self._offboard_pending = False
            acts.append(act.EnterOffboard())
        return acts

    def _link_up(self, inp: Inputs, phase: Phase) -> None:
        """The autopilot link up this tick: a recovery follows the mode the autopilot is in."""
        now, tel = inp.now, inp.fc.tel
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
            elif phase in _TRACKING and tel.mode != "manual":
                self._offboard_pending = True  # (a pilot's mode: taken over, next)
        hs = inp.fc.handshakes
        if hs != self._handshakes_seen:
            if self._handshakes_seen:  # the first handshake is the link coming up
                log.info("flight-controller link back (handshake %d)", hs)
            self._handshakes_seen = hs

    def _command(
        self, st: tuple[np.ndarray, np.ndarray], ts: float, dt: float, inp: Inputs,
        acts: list[Action],
    ) -> None:  # fmt: skip
        show = self.show
        assert show is not None
        now, tel = inp.now, inp.fc.tel
        if self._est is None:
            dt_s = self._samples.dt(tel, dt)
            if dt_s is None:
                return  # nothing new measured: the last setpoint stands
            dt = dt_s
            if tel.pos_seq:
                # Compare the sample with the plan at the time it was taken.
                ts -= min(max(now - tel.pos_time, 0.0), 0.2)
        pos, vel = st
        ref = self.reference(ts)
        r = slice(0, 1)  # the reference holds this drone's row first (see load_slot)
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
        acts.append(act.setpoint_of(cmd, (vx, vy, vz), show.cs.axes, show.home_t))
        self.stats.setpoints += 1
        rgb = show.lights.due(ts, now) if show.lights is not None else None
        if rgb is not None:
            acts.append(act.SetLed(rgb))
        self.stats.max_setpoint_xy = max(self.stats.max_setpoint_xy, math.hypot(vx, vy))
        px, py, pz = pos.tolist()
        flags = _FLYING
        if self.life.phase is Phase.SHOW:
            flags = _FLYING_SHOW
            rx, ry, rz = ref.pos[0].tolist()
            self.stats.track_err.append(math.sqrt((px - rx) ** 2 + (py - ry) ** 2 + (pz - rz) ** 2))
        vn, ve, vu = vel.tolist()
        acts.append(act.SendState(ts, (px, py, pz), (vn, ve, vu), int(flags)))
        self.stats.ticks += 1
        if self.cfg.log_dir is not None:
            alive = int(np.count_nonzero(nb.weight))
            est = show.controller.estimates[0]
            acts.append(act.LogRow(ts, str(self.life.phase), pos, vel, alive, est, v))
