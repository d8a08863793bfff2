"""One simulated vehicle's autopilot: modes, arming, commands, setpoints, failsafes, battery.

Sans-io: :meth:`Vehicle.handle` takes a typed inbound message and the simulated
time and returns the replies; :meth:`Vehicle.control` takes the vehicle's true
kinematics and returns the velocity setpoint for the plant; :meth:`Vehicle.telemetry`
returns the messages due on one link. No sockets, no clocks read here.

Frames: the fleet's local frame (x north, y east, z up, m) for kinematics; the
vehicle's MAVLink local frame is NED around its own home (its EKF origin), as on
PX4 and ArduPilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from shared.autopilot_modes import CUSTOM_MODE_ENABLED, Flavour, Mode, ModeCodec
from shared.geodesy import GeoOrigin, geodetic_to_local
from sim.sitl import guidance as gd
from sim.sitl import params as pm
from sim.sitl import telemetry as tm
from sim.sitl.battery import Battery, pack_capacity
from sim.sitl.inbound import (
    CommandIn,
    FtpIn,
    GcsHeartbeat,
    Inbound,
    LedControlIn,
    MissionIn,
    ParamIn,
    PingIn,
    RequestStreamIn,
    SetModeIn,
    SetpointIn,
    TimesyncIn,
)
from sim.sitl.params import (
    MAV_PARAM_TYPE_REAL32,
    ParamStore,
    Tuning,
    default_params,
    param_ranges,
)
from sim.sitl.setpoints import Setpoint, Vec3, alt_to_amsl, interpret

__all__ = ["Kinematics", "Reply", "Vehicle", "VehicleConfig"]

# MAV_RESULT / MAV_CMD / MAV_LANDED_STATE / MAV_STATE values used below.
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
CMD_NAV_WAYPOINT = 16
CMD_NAV_LOITER_UNLIM = 17
CMD_NAV_RTL = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
MSG_SET_MODE = 11  # ArduPilot acks SET_MODE with COMMAND_ACK.command = MAVLINK_MSG_ID_SET_MODE
CMD_DO_CHANGE_SPEED = 178
CMD_DO_SET_HOME = 179
CMD_DO_REPOSITION = 192
CMD_GET_HOME_POSITION = 410
CMD_ARM_DISARM = 400
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_PROTOCOL_VERSION = 519
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
FORCE_MAGIC = 21196
FORCE_ARM_MAGIC_APM = 2989  # ArduPilot's magic_force_arm_value (arming only)
INT32_MAX = 2**31 - 1  # COMMAND_INT x/y "no change" (PX4)
INT_NAN_BITS = 0x7FF80000  # a NaN's bits in COMMAND_INT x/y: PX4 denies the command
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 1, 2, 3, 4
STANDBY, ACTIVE, CRITICAL = 3, 4, 5
MISSION_ACCEPTED, MISSION_UNSUPPORTED = 0, 3

G = 9.80665
# Modes that fly on the estimate's position: refused (and no arming in them) without one.
_NEEDS_POSITION = frozenset(
    (Mode.GUIDED, Mode.HOLD, Mode.BRAKE, Mode.RTL, Mode.POSCTL, Mode.TAKEOFF, Mode.MISSION)
)
# The commands that ask for one message (the legacy ones stand for REQUEST_MESSAGE of it).
_REQUESTS = {
    CMD_REQUEST_MESSAGE: -1,
    CMD_GET_HOME_POSITION: tm.HOME_POSITION,
    CMD_REQUEST_AUTOPILOT_CAPABILITIES: tm.AUTOPILOT_VERSION,
    CMD_REQUEST_PROTOCOL_VERSION: tm.PROTOCOL_VERSION,
}


@dataclass(frozen=True)
class Reply:
    """A message to send; ``link`` None means on every link (a state change everyone sees)."""

    message: tm.WireMessage
    link: int | None


@dataclass(frozen=True)
class Kinematics:
    """True state from the plant: local frame (x north, y east, z up) [m, m/s, m/s²]."""

    pos: Vec3
    vel: Vec3
    accel: Vec3
    on_ground: bool
    lat: float
    lon: float
    alt_amsl: float


@dataclass(frozen=True)
class VehicleConfig:
    """Per-vehicle settings that are not MAVLink parameters."""

    flavour: Flavour = Flavour.PX4
    gps_delay_s: float = 0.0  # no GPS fix (arming denied) for this long after boot
    rate_scale: float = 1.0  # multiplies every default stream rate
    max_stream_hz: float = tm.MAX_STREAM_HZ  # the fastest stream [Hz]: the fleet's sub-tick rate
    unix_epoch: float = 1.7e9  # UTC at boot [s] (SYSTEM_TIME, GPS_RAW_INT); the fleet sets it
    cells: int = 4
    # The plant takes a GUIDED setpoint's acceleration as a feed-forward of its own
    # (the autopilot model): handed over as ``accel_ff``, not folded into the velocity.
    feedforward: bool = False
    # How far the vehicle behaves as the real autopilot does (sim.sitl.realism.realistic
    # sets these); the defaults are the ideal vehicle: ready for a show at once.
    boot_mode: Mode | None = None  # None: GUIDED (ArduPilot) / AUTO.LOITER (PX4)
    hold_when_positioned: bool = False  # PX4: the boot mode becomes Hold with a position
    streams_on_request: bool = False  # nothing but HEARTBEAT until a client asks
    ekf_converge_s: float = 0.0  # no position for this long after boot [s]
    gnss_clock: bool = False  # SYSTEM_TIME from the GNSS: 0 before a fix, then lagging
    gnss_time_lag_s: float = 0.0  # how far SYSTEM_TIME lags UTC [s]
    takeoff_delay_s: float = 0.0  # on the ground this long after arming / a takeoff [s]
    land_disarm_s: float | None = None  # ArduPilot: touchdown to disarm [s] (None: 1 s)
    guided_timeout_stops: bool = False  # ArduPilot: GUID_TIMEOUT stops in GUIDED (no BRAKE)


_ZERO: Vec3 = (0.0, 0.0, 0.0)


def _finite(v: float) -> bool:
    return math.isfinite(v)


def _i(v: float) -> int:
    """A float command parameter as an int; -1 for NaN/inf (never matches a real value)."""
    return int(v) if math.isfinite(v) and abs(v) < 2**53 else -1


@dataclass
class Vehicle:
    """Autopilot behaviour of one vehicle (system id ``sysid``, component 1)."""

    sysid: int
    home: Vec3  # local frame, m
    origin: GeoOrigin
    config: VehicleConfig = field(default_factory=VehicleConfig)
    boot_time: float = 0.0
    n_links: int = 2

    def __post_init__(self) -> None:
        self.codec = ModeCodec(self.config.flavour)
        self.params = ParamStore(
            default_params(self.config.flavour, self.sysid), param_ranges(self.config.flavour)
        )
        self.tuning = Tuning.from_params(self.config.flavour, self.params)
        px4 = self.config.flavour is Flavour.PX4
        boot = self.config.boot_mode
        self.mode = boot if boot is not None else Mode.HOLD if px4 else Mode.GUIDED
        self._boot_mode_held = self.config.hold_when_positioned  # no mode change yet
        self.armed = False
        self.led_rgb = 0
        self.battery = Battery(pack_capacity(self.tuning.capacity_mah), self.config.cells)
        self.yaw = 0.0
        self.yaw_rate = 0.0
        self.failsafe = ""
        rates = {tm.HEARTBEAT: 1.0} if self.config.streams_on_request else None
        self.schedules = [
            tm.StreamSchedule(
                rates,
                rate_scale=self.config.rate_scale,
                phase=self._phase(),
                max_hz=self.config.max_stream_hz,
            )
            for _ in range(self.n_links)
        ]
        self._sp = Setpoint()
        self.accel_ff: Vec3 = _ZERO  # the plant's acceleration feed-forward [m/s²], local
        self._sp_time = -math.inf
        self._sp_streamed = False  # setpoints arrived since GUIDED was entered
        self._target: Vec3 = self.home  # hold / land / takeoff point, local frame
        self._takeoff_alt = 0.0
        self._rtl_phase = 0
        self._landed_since: float | None = None
        self._armed_at = 0.0
        self._lift_at = -math.inf  # the motors can lift the vehicle from this time on
        self._gcs_seen: float | None = None  # last heartbeat from MAV_GCS_SYSID (ArduPilot)
        self._flying = False
        self._kin = Kinematics(self.home, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True, 0.0, 0.0, 0.0)
        # What the position telemetry reports where a sensor model is applied (the fleet
        # sets it): (position, velocity) local frame [m, m/s] and their sample time [s];
        # None: the truth, sampled as sent.
        self.measured: tuple[Vec3, Vec3, float] | None = None
        self._now = self.boot_time
        self.home_geo = (self.origin.lat, self.origin.lon, self.origin.alt)
        self._speed_limit: float | None = None
        self.unix_epoch = self.config.unix_epoch  # UTC at boot [s]; the fleet re-anchors it

    # ---- state -------------------------------------------------------------------------

    def _phase(self) -> float:
        """This vehicle's stream phase: spread over the fleet, never 0 (1st send not bunched)."""
        return (self.sysid * 0.381966) % 1.0 or 0.5

    @property
    def flavour(self) -> Flavour:
        return self.config.flavour

    def set_home_geo(self, lat: float, lon: float, alt: float) -> None:
        self.home_geo = (lat, lon, alt)

    def retune(self) -> None:
        """Re-read the parameters (after overrides at start-up and after each PARAM_SET):
        the tuning, and the pack's capacity (BAT1_CAPACITY / BATT_CAPACITY, mAh)."""
        self.tuning = Tuning.from_params(self.flavour, self.params)
        self.battery.capacity_mah = pack_capacity(self.tuning.capacity_mah)

    def observe(self, kin: Kinematics) -> None:
        """Take the true state (the fleet calls this after each plant step)."""
        self._kin = kin

    def gps_ok(self, now: float) -> bool:
        return now - self.boot_time >= self.config.gps_delay_s

    def positioned(self, now: float) -> bool:
        """Whether the estimator has converged (a position to report and to fly on)."""
        return now - self.boot_time >= self.config.ekf_converge_s

    def landed_state(self) -> int:
        if not self._flying:
            return ON_GROUND
        if self.mode is Mode.TAKEOFF or self._takeoff_alt > 0.0:
            return TAKING_OFF
        if self.mode is Mode.LAND or (self.mode is Mode.RTL and self._rtl_phase == 3):
            return LANDING
        return IN_AIR

    def mode_name(self) -> str:
        return self.codec.name(self.mode)

    # ---- inbound -----------------------------------------------------------------------

    def accepts(self, msg: Inbound) -> bool:
        """Whether ``msg`` is for this vehicle (target system 0 = broadcast)."""
        if isinstance(msg, GcsHeartbeat | TimesyncIn):
            return True
        if msg.target_system not in (0, self.sysid):
            return False
        return msg.target_component in (0, 1) or isinstance(msg, SetModeIn)

    def handle(self, msg: Inbound, link: int, now: float) -> list[Reply]:
        """React to one inbound message; the replies go back on ``link`` unless marked all."""
        self._now = now
        if not self.accepts(msg):
            return []
        match msg:
            case CommandIn():
                return self._command(msg, link, now)
            case SetpointIn():
                self._setpoint(msg, now)
                return []
            case SetModeIn():
                return [self._set_mode_msg(msg, link, now)]
            case ParamIn():
                return self._param(msg, link)
            case MissionIn():
                return self._mission(msg, link)
            case TimesyncIn():
                if msg.tc1 == 0:
                    tc = int((now - self.boot_time) * 1e9)
                    return [Reply(tm.timesync(tc, msg.ts1), link)]
                return []
            case PingIn():
                if msg.target_system == 0:
                    ping = tm.ping(msg.time_usec, msg.seq, msg.src_system, msg.src_component)
                    return [Reply(ping, link)]
                return []
            case LedControlIn():
                self._led(msg)
                return []
            case FtpIn():
                opens = msg.opcode in (4, 6, 7)
                err = tm.FTP_ERR_FILE_NOT_FOUND if opens else tm.FTP_ERR_UNKNOWN_COMMAND
                nak = tm.ftp_nak(
                    msg.seq, msg.session, msg.opcode, err, msg.src_system, msg.src_component
                )
                return [Reply(nak, link)]
            case RequestStreamIn():
                self.schedules[link].request_stream(msg.stream_id, msg.rate_hz, msg.start)
                return []
            case GcsHeartbeat():
                if msg.src_system == self.tuning.gcs_sysid:
                    self._gcs_seen = now
                return []
        return []

    def _set_mode_msg(self, msg: SetModeIn, link: int, now: float) -> Reply:
        """SET_MODE (message 11). ArduPilot (GCS_Common.cpp handle_set_mode) takes it only
        with CUSTOM_MODE_ENABLED in base_mode (else DENIED) and acks it as command 11.
        PX4 (mavlink_receiver.cpp) turns it into MAV_CMD_DO_SET_MODE and acks that (176)."""
        if self.flavour is Flavour.ARDUPILOT:
            if not msg.base_mode & CUSTOM_MODE_ENABLED:
                return self._ack(MSG_SET_MODE, DENIED, msg, link)
            mode = self.codec.decode_custom(msg.custom_mode)
            result = self._set_mode(mode, now)
            # ArduPilot answers FAILED when set_mode refuses (unknown mode included).
            result = FAILED if result in (DENIED, UNSUPPORTED) else result
            return self._ack(MSG_SET_MODE, result, msg, link)
        result = self._refusal(self._set_mode(self.codec.decode_custom(msg.custom_mode), now))
        return self._ack(CMD_DO_SET_MODE, result, msg, link)

    def _refusal(self, result: int) -> int:
        """A refused arm, disarm or mode change acked as the flavour acks it: PX4's commander
        answers TEMPORARILY_REJECTED (Commander.cpp, ``TRANSITION_DENIED``), ArduPilot FAILED
        (GCS_Common.cpp handle_command_component_arm_disarm, _set_mode_common)."""
        if result != DENIED:
            return result
        return TEMPORARILY_REJECTED if self.flavour is Flavour.PX4 else FAILED

    def _ack(self, command: int, result: int, msg: Inbound, link: int) -> Reply:
        return Reply(tm.command_ack(command, result, msg.src_system, msg.src_component), link)

    def _led(self, msg: LedControlIn) -> None:
        # ArduPilot's convention: pattern 255 (custom) with 3 bytes = R, G, B; pattern 0 = off.
        if msg.pattern == 0:
            self.led_rgb = 0
        elif len(msg.custom) >= 3:
            r, g, b = msg.custom[0], msg.custom[1], msg.custom[2]
            self.led_rgb = r << 16 | g << 8 | b

    def _command(self, c: CommandIn, link: int, now: float) -> list[Reply]:
        p = c.params
        cmd = c.command
        out: list[Reply] = []
        if c.is_int and self.flavour is Flavour.PX4 and p[4] == p[5] == INT_NAN_BITS:
            # PX4 (mavlink_receiver.cpp): x and y that are a float NaN's bits sent as int32
            # ("NAN was by accident sent as int") → DENIED before the command is looked at.
            return [self._ack(cmd, DENIED, c, link)]
        if cmd == CMD_ARM_DISARM:
            arm = _finite(p[0]) and p[0] > 0.5
            magic = _i(p[1])
            apm_force = arm and self.flavour is Flavour.ARDUPILOT and magic == FORCE_ARM_MAGIC_APM
            result = self._refusal(self._arm(arm, magic == FORCE_MAGIC or apm_force, now))
        elif cmd == CMD_NAV_TAKEOFF:
            result = self._takeoff(p[6], now)
        elif cmd == CMD_NAV_LAND:
            result = self._refusal(self._set_mode(Mode.LAND, now))
        elif cmd == CMD_NAV_RTL:
            result = self._refusal(self._set_mode(Mode.RTL, now))
        elif cmd == CMD_NAV_LOITER_UNLIM:
            result = self._refusal(self._set_mode(Mode.HOLD, now))
        elif cmd == CMD_DO_SET_MODE:
            result = self._set_mode(self.codec.decode_do_set_mode(p[0], p[1], p[2]), now)
            if self.flavour is Flavour.ARDUPILOT and result != ACCEPTED:
                # GCS_Common.cpp _set_mode_common: DENIED without CUSTOM_MODE_ENABLED,
                # FAILED when set_mode refuses (an unknown mode included), as for SET_MODE.
                base = _i(p[0])
                result = FAILED if base > 0 and base & CUSTOM_MODE_ENABLED else DENIED
            else:
                result = self._refusal(result)
        elif cmd == CMD_DO_CHANGE_SPEED:
            self._speed_limit = p[1] if _finite(p[1]) and p[1] > 0 else None
            result = ACCEPTED
        elif cmd == CMD_DO_REPOSITION:
            result = self._reposition(c, now)
        elif cmd in _REQUESTS:
            mid = _i(p[0]) if cmd == CMD_REQUEST_MESSAGE else _REQUESTS[cmd]
            one = self.build(mid)
            result = ACCEPTED if one is not None else UNSUPPORTED
            if mid in tm.POSITION_MESSAGES and not self.positioned(now):
                result, one = ACCEPTED, None  # no position yet: nothing to send
            out.append(self._ack(cmd, result, c, link))
            if one is not None:
                out.append(Reply(one, link))
            return out
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            mid = _i(p[0])
            ok = self.offers(mid) and self.schedules[link].set_interval(
                mid, p[1] if _finite(p[1]) else 0.0
            )
            result = ACCEPTED if ok else UNSUPPORTED
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            # MESSAGE_INTERVAL on this link, as both autopilots answer: the interval in µs,
            # -1 for a stream turned off, 0 for a message this vehicle does not stream.
            mid = _i(p[0])
            iv = self.schedules[link].interval(mid)
            us = round(iv * 1e6) if iv > 0 else (-1 if mid in tm.STREAMABLE else 0)
            out.append(self._ack(cmd, ACCEPTED, c, link))
            out.append(Reply(tm.message_interval(mid, us), link))
            return out
        else:
            result = UNSUPPORTED
        return [self._ack(cmd, result, c, link)]

    def _arm(self, arm: bool, force: bool, now: float) -> int:
        if arm:
            if self.armed:
                return ACCEPTED
            if not force:
                # ArduPilot's ARMING_CHECK 0 skips the configurable checks (the battery's);
                # a GPS fix stays required: its position modes need one (mandatory checks).
                checks = self.tuning.arming_checks
                if not self.gps_ok(now) or (checks and self.battery.soc < 0.15):
                    return DENIED
                if self.mode in (Mode.LAND, Mode.RTL, Mode.MISSION):
                    return DENIED
                if self.mode in _NEEDS_POSITION and not self.positioned(now):
                    return DENIED  # ArduCopter "Need Position Estimate", PX4 likewise
                stale = now - self._sp_time > self.tuning.setpoint_timeout
                if self.flavour is Flavour.PX4 and self.mode is Mode.GUIDED and stale:
                    return DENIED
            self.armed = True
            self.failsafe = ""  # a failsafe belongs to the flight it happened in
            self._armed_at = now
            self._lift_at = now + self.config.takeoff_delay_s
            self._landed_since = None
            self._target = self._kin.pos
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if self._flying and not force:
            return DENIED
        self._disarm()
        return ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self.failsafe = ""
        self._takeoff_alt = 0.0
        self._landed_since = None
        if self.flavour is Flavour.PX4 and self.mode in (Mode.LAND, Mode.RTL, Mode.TAKEOFF):
            self.mode = Mode.HOLD

    def _takeoff(self, alt_param: float, now: float) -> int:
        t = self.tuning
        home_z = self.home[2]
        if self.flavour is Flavour.PX4:
            rel = t.takeoff_alt if not _finite(alt_param) else alt_param - self.home_geo[2]
            if rel < 1.0:
                rel = t.takeoff_alt
            if rel <= 0.0:  # MIS_TAKEOFF_ALT 0 (its minimum): nowhere to climb to
                return DENIED
        else:
            # ArduCopter (Mode::do_user_takeoff_U_m) refuses with FAILED: disarmed, in a mode
            # without user takeoff, or a height at or below the current one.
            user_takeoff = (Mode.GUIDED, Mode.HOLD, Mode.ALTCTL, Mode.POSCTL)
            if not self.armed or self.mode not in user_takeoff:
                return FAILED
            if _finite(alt_param) and alt_param <= self._kin.pos[2] - home_z:
                return FAILED
            rel = alt_param if _finite(alt_param) else t.takeoff_alt
        if not self.armed:
            return DENIED
        target = home_z + rel
        if self._takeoff_alt > 0.0:  # already taking off: a resend, or a new height
            if (
                self.flavour is Flavour.ARDUPILOT
                and self._flying
                and abs(target - self._takeoff_alt) > 1e-3
            ):
                # ArduCopter (do_user_takeoff) refuses once off the ground (not
                # land_complete); a resend of the same takeoff (a lost ack) stays ACCEPTED.
                return FAILED
            self._takeoff_alt = target
            return ACCEPTED
        if self._flying:
            if self.flavour is Flavour.ARDUPILOT:
                return FAILED
            if self._kin.pos[2] >= target:
                return ACCEPTED
        x, y, _ = self._kin.pos
        self._target = (x, y, target)
        self._takeoff_alt = target
        if not self._flying:
            self._lift_at = max(self._lift_at, now + self.config.takeoff_delay_s)
        if self.flavour is Flavour.PX4:
            self.mode = Mode.TAKEOFF  # an operator's mode change: it ends a failsafe
            self.failsafe = ""
        else:
            self._sp = Setpoint(pos=self._target)
            self._sp_streamed = False
        return ACCEPTED

    def _set_mode(self, mode: Mode | None, now: float) -> int:
        """An operator's mode change; an accepted one ends any failsafe (the operator took over)."""
        result = self._change_mode(mode, now)
        if result == ACCEPTED:
            self.failsafe = ""
        return result

    def _change_mode(self, mode: Mode | None, now: float) -> int:
        if mode is None:
            return UNSUPPORTED
        if mode is self.mode:
            return ACCEPTED
        if mode is Mode.MISSION:
            return DENIED  # no mission loaded
        if mode in _NEEDS_POSITION and not self.positioned(now):
            return DENIED  # both autopilots refuse a position mode without a position
        px4 = self.flavour is Flavour.PX4
        if mode is Mode.GUIDED and px4 and now - self._sp_time > self.tuning.setpoint_timeout:
            return DENIED  # PX4: OFFBOARD needs a setpoint stream first
        if mode is Mode.TAKEOFF:
            return ACCEPTED if self._takeoff(math.nan, now) == ACCEPTED else DENIED
        self._enter(mode, now)
        return ACCEPTED

    def _enter(self, mode: Mode, now: float) -> None:
        self.mode = mode
        self._boot_mode_held = False
        if mode is not Mode.TAKEOFF:
            self._takeoff_alt = 0.0
        x, y, z = self._kin.pos
        if mode in (Mode.HOLD, Mode.BRAKE, Mode.POSCTL, Mode.ALTCTL, Mode.MANUAL, Mode.LAND):
            self._target = (x, y, z)
        elif mode is Mode.GUIDED:
            self._sp_streamed = now - self._sp_time <= self.tuning.setpoint_timeout
            if not self._sp_streamed:
                self._sp = Setpoint(pos=(x, y, z))
        elif mode is Mode.RTL:
            self._rtl_phase = 0

    def _reposition(self, c: CommandIn, now: float) -> int:
        p = c.params
        if not self._flying:
            return DENIED
        x, y, z = self._kin.pos
        px4 = self.flavour is Flavour.PX4
        if c.is_int and px4 and p[4] == p[5] == INT32_MAX:
            lat = lon = math.nan  # PX4 (mavlink_receiver.cpp): INT32_MAX x and y = no change
        elif c.is_int and p[4] != 0 and p[5] != 0:
            lat, lon = p[4] * 1e-7, p[5] * 1e-7
        elif not c.is_int and _finite(p[4]) and _finite(p[5]):
            lat, lon = p[4], p[5]
        else:
            lat = lon = math.nan
        if not px4 and _finite(lat) and not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
            # ArduCopter (handle_command_int_do_reposition; COMMAND_LONG is converted to it):
            # check_latlng fails → DENIED, nothing changes.
            return DENIED
        if _finite(lat):
            alt = (
                self.origin.alt + z
                if not _finite(p[6])
                else alt_to_amsl(p[6], c.frame, self.home_geo[2])
            )
            loc = geodetic_to_local(self.origin, lat, lon, alt)
            x, y, z = float(loc[0]), float(loc[1]), float(loc[2])
        elif px4 and _finite(p[6]):  # PX4 (Navigator): the altitude applies on its own
            z = alt_to_amsl(p[6], c.frame, self.home_geo[2]) - self.origin.alt
        if px4:  # PX4: hold (AUTO.LOITER) at the new position
            self.failsafe = ""  # an operator's mode change ends a failsafe
            self._enter(Mode.HOLD, now)
            self._target = (x, y, z)
            return ACCEPTED
        # ArduCopter: a guided target; outside GUIDED only with the change-mode flag (bit 0).
        if self.mode is not Mode.GUIDED:
            if not _i(p[1]) & 1:
                return DENIED
            self._enter(Mode.GUIDED, now)
            self.failsafe = ""
        self._sp = Setpoint(pos=(x, y, z))
        self._sp_streamed = False
        return ACCEPTED

    def _setpoint(self, s: SetpointIn, now: float) -> None:
        sp = interpret(
            s,
            yaw=self.yaw,
            pos=self._kin.pos,
            home=self.home,
            home_amsl=self.home_geo[2],
            origin=self.origin,
            flavour=self.flavour,
        )
        if sp is None:
            return
        self._sp = sp
        self._sp_time = now
        if self.mode is Mode.GUIDED:
            self._sp_streamed = True
            # A stream cancels a takeoff in progress (ArduCopter: unless it only sets a position).
            if self.flavour is Flavour.PX4 or sp.pos is None:
                self._takeoff_alt = 0.0

    def _param(self, p: ParamIn, link: int) -> list[Reply]:
        store = self.params
        count = len(store)
        if p.kind == "list":
            return [
                Reply(tm.param_value(n, v, count, i), link)
                for i, (n, v) in enumerate(store.items())
            ]
        if p.kind == "read":
            hit = store.by_index(p.index) if p.index >= 0 else None
            if hit is None and p.name in store:
                hit = (p.name, store.get(p.name))
            if hit is None:
                return []
            return [Reply(tm.param_value(hit[0], hit[1], count, store.index(hit[0])), link)]
        if self.flavour is Flavour.PX4:
            # PX4 (mavlink_parameters.cpp): an unknown name or a type other than the
            # parameter's (all REAL32 here: an INT32 write would carry an int's bytes) is
            # refused with a STATUSTEXT and no PARAM_VALUE; nothing changes.
            if p.name not in store:
                return [Reply(tm.statustext(f"[pm] unknown param: {p.name}"), link)]
            if p.param_type != MAV_PARAM_TYPE_REAL32:
                text = f"[pm] param types mismatch param: {p.name}"
                return [Reply(tm.statustext(text), link)]
            if _finite(p.value) and not store.admits(p.name, p.value):
                # Outside the documented range (the firmware leaves it to the GCS; this SITL
                # refuses it as it refuses the wrong type): a STATUSTEXT, no PARAM_VALUE.
                r = store.range(p.name)
                span = f" ({r.lo:g}..{r.hi:g})" if r is not None else ""
                text = f"[pm] param out of range: {p.name}{span}"
                return [Reply(tm.statustext(text), link)]
        # ArduPilot (GCS_Param.cpp handle_param_set) takes the float whatever the type;
        # NaN/inf and (here) a value outside the documented range: no PARAM_VALUE.
        if not _finite(p.value) or not store.set(p.name, p.value):
            return []
        self.retune()
        msg = tm.param_value(p.name, store.get(p.name), count, store.index(p.name))
        return [Reply(msg, None)]

    def _mission(self, m: MissionIn, link: int) -> list[Reply]:
        if m.kind == "list":
            return [Reply(tm.mission_count(m.src_system, m.src_component, m.mission_type), link)]
        if m.kind == "clear" or (m.kind == "count" and m.count == 0):
            ack = tm.mission_ack(m.src_system, m.src_component, MISSION_ACCEPTED, m.mission_type)
            return [Reply(ack, link)]
        if m.kind in ("count", "request"):
            ack = tm.mission_ack(m.src_system, m.src_component, MISSION_UNSUPPORTED, m.mission_type)
            return [Reply(ack, link)]
        return []

    # ---- control -----------------------------------------------------------------------

    def control(self, now: float, dt: float, kin: Kinematics) -> Vec3:
        """Advance the autopilot by ``dt`` at ``now`` and give the plant's velocity setpoint."""
        self._kin = kin
        self._now = now
        self.accel_ff = _ZERO
        self.battery.step(dt, self.armed, kin.on_ground, kin.vel, kin.accel)
        if self._boot_mode_held and self.positioned(now):
            self._enter(Mode.HOLD, now)  # PX4 with no RC: Hold once it has a position
        if not self.armed:
            self._flying = not kin.on_ground
            return (0.0, 0.0, -G if self._flying else 0.0)
        if kin.on_ground and (
            (self._takeoff_alt <= 0.0 and not self._wants_up()) or now < self._lift_at
        ):
            return self._on_ground(now)
        self._flying = True
        self._landed_since = None
        self._failsafes(now)
        v = self._behaviour(kin)
        self._yaw_step(dt)
        return v

    def _wants_up(self) -> bool:
        if self.mode is not Mode.GUIDED or self.flavour is not Flavour.PX4:
            return False
        vel = self._sp.vel
        return (vel is not None and vel[2] > 0.1) or (
            self._sp.pos is not None and self._sp.pos[2] > self._kin.pos[2] + 0.2
        )

    def _on_ground(self, now: float) -> Vec3:
        if self._flying:  # touchdown
            self._flying = False
            self._landed_since = now
        t = self.tuning
        after_land = t.disarm_after_land
        if self.config.land_disarm_s is not None and self.flavour is Flavour.ARDUPILOT:
            after_land = self.config.land_disarm_s
        if (self._landed_since is not None and now - self._landed_since >= after_land) or (
            self._landed_since is None
            and t.disarm_preflight > 0
            and now - self._armed_at >= t.disarm_preflight
        ):
            self._disarm()
        return (0.0, 0.0, 0.0)

    def _failsafes(self, now: float) -> None:
        t = self.tuning
        if self.battery.soc < 0.05 and self.mode not in (Mode.LAND, Mode.RTL):
            self.failsafe = "battery"
            self._enter(Mode.LAND, now)
            return
        if self._gcs_lost(now):
            return
        if self.mode is Mode.GUIDED and self._sp_streamed:
            if now - self._sp_time > t.setpoint_timeout:
                if self.flavour is Flavour.ARDUPILOT and self.config.guided_timeout_stops:
                    # ArduCopter (mode_guided.cpp): past GUID_TIMEOUT a velocity target is
                    # zeroed and the vehicle stops, still in GUIDED; no failsafe is raised.
                    self._sp = Setpoint(pos=self._kin.pos)
                    self._sp_streamed = False
                    return
                self.failsafe = "setpoint timeout"
                self._setpoint_lost(now)
        elif (
            self.failsafe == "setpoint timeout"
            and self.mode in (Mode.HOLD, Mode.BRAKE)
            and now - self._sp_time > t.setpoint_timeout + t.setpoint_land_after
        ):
            self._enter(Mode.LAND, now)

    def _gcs_lost(self, now: float) -> bool:
        """ArduCopter's GCS failsafe: armed and flying, with FS_GCS_ENABLE set, no heartbeat
        from system MAV_GCS_SYSID for FS_GCS_TIMEOUT once one was heard. 1 (RTL) and 3, 6
        (their RTL forms) return; the others land. True when it acted."""
        t = self.tuning
        if (
            self.flavour is not Flavour.ARDUPILOT
            or not t.gcs_failsafe
            or self._gcs_seen is None
            or now - self._gcs_seen <= t.gcs_timeout
            or self.failsafe == "gcs"
            or self.mode in (Mode.LAND, Mode.RTL)
        ):
            return False
        self.failsafe = "gcs"
        self._enter(Mode.RTL if t.gcs_failsafe in (1, 3, 6) else Mode.LAND, now)
        return True

    def _setpoint_lost(self, now: float) -> None:
        """Setpoint-loss failsafe. ArduCopter: BRAKE (then LAND after SIM_SP_LAND_T).
        PX4: COM_OBL_RC_ACT: 3 Return, 4 Land, 5 Hold (held), 6 Terminate and 7 Disarm
        (motors off); 0-2 (Position, Altitude, Stabilized) need sticks this SITL has not,
        so PX4's fallback: hold, then LAND after SIM_SP_LAND_T."""
        if self.flavour is not Flavour.PX4:
            self._enter(Mode.BRAKE, now)
            return
        action = self.tuning.setpoint_loss_action
        if action == pm.OBL_RETURN:
            self._enter(Mode.RTL, now)
        elif action == pm.OBL_LAND:
            self._enter(Mode.LAND, now)
        elif action in (pm.OBL_TERMINATE, pm.OBL_DISARM):
            self._disarm()
        else:
            self._enter(Mode.HOLD, now)
            if action == pm.OBL_HOLD:
                self.failsafe = "setpoint timeout, hold"  # held, no LAND after it

    def _lim(self) -> gd.Limits:
        t = self.tuning
        return gd.Limits(t.up_vel_max, t.down_vel_max, self._speed_limit)

    def _behaviour(self, kin: Kinematics) -> Vec3:
        t = self.tuning
        lim = self._lim()
        pos = kin.pos
        if self._takeoff_alt > 0.0:
            if pos[2] >= self._takeoff_alt - 0.1:
                self._target = (self._target[0], self._target[1], self._takeoff_alt)
                self._takeoff_alt = 0.0
                if self.flavour is Flavour.PX4:
                    self.mode = Mode.HOLD
                return gd.goto(pos, self._target, t.cruise, lim)
            return gd.climb(pos, self._target, self._takeoff_alt, t.takeoff_speed, t.cruise, lim)
        if self.mode is Mode.GUIDED:
            xy_pos_max = max(t.cruise, t.xy_vel_max)
            if not self.config.feedforward:
                return gd.track(pos, self._sp, t.xy_vel_max, xy_pos_max, lim)
            acc = self._sp.acc
            if acc is not None:
                self.accel_ff = (
                    acc[0] if acc[0] == acc[0] else 0.0,  # NaN (a masked PX4 axis): none
                    acc[1] if acc[1] == acc[1] else 0.0,
                    acc[2] if acc[2] == acc[2] else 0.0,
                )
            return gd.track(pos, self._sp, t.xy_vel_max, xy_pos_max, lim, acc_lead=0.0)
        if self.mode is Mode.LAND:
            return gd.descend(pos, self._target, self._sink(pos), t.cruise, lim)
        if self.mode is Mode.RTL:
            return self._rtl(pos, lim)
        return gd.goto(pos, self._target, t.cruise, lim)

    def _sink(self, pos: Vec3) -> float:
        t = self.tuning
        return t.land_speed_high if pos[2] - self.home[2] > 10.0 else t.land_speed

    def _rtl(self, pos: Vec3, lim: gd.Limits) -> Vec3:
        """Climb to the return altitude, fly home at it, land there."""
        t = self.tuning
        hx, hy, hz = self.home
        if self._rtl_phase == 0:
            self._target = (pos[0], pos[1], max(hz + t.rtl_alt, pos[2]))
            self._rtl_phase = 1
        if self._rtl_phase == 1:
            if pos[2] >= self._target[2] - 0.3:
                self._rtl_phase = 2
                self._target = (hx, hy, self._target[2])
            return gd.goto(pos, self._target, t.cruise, lim)
        if self._rtl_phase == 2:
            if math.hypot(hx - pos[0], hy - pos[1]) < 0.5:
                self._rtl_phase = 3
            return gd.goto(pos, self._target, t.cruise, lim)
        return gd.descend(pos, self.home, self._sink(pos), t.cruise, lim)

    def _yaw_step(self, dt: float) -> None:
        sp = self._sp
        guided = self.mode is Mode.GUIDED
        rate = gd.yaw_rate(self.yaw, sp.yaw if guided else None, sp.yaw_rate if guided else None)
        self.yaw_rate = rate
        self.yaw = (self.yaw + rate * dt + math.pi) % (2 * math.pi) - math.pi

    # ---- telemetry ---------------------------------------------------------------------

    def _position(self, now: float) -> tuple[int, Vec3, Vec3]:
        """(time_boot_ms, NED position from home [m], NED velocity [m/s]) of the position
        telemetry at ``now``: the sensor's reading and its sample time where one is
        applied, else the truth."""
        hx, hy, hz = self.home
        if self.measured is not None:
            (px, py, pz), (vx, vy, vz), t = self.measured
        else:
            kin = self._kin
            (px, py, pz), (vx, vy, vz), t = kin.pos, kin.vel, now
        return self._boot_ms(t), (px - hx, py - hy, -(pz - hz)), (vx, vy, -vz)

    def snapshot(self) -> tm.VehicleSnapshot:
        kin = self._kin
        now = self._now
        hx, hy, hz = self.home
        px, py, pz = kin.pos
        vx, vy, vz = kin.vel
        roll, pitch = gd.tilt(self.yaw, kin.accel) if self._flying else (0.0, 0.0)
        gps = self.gps_ok(now)
        health = tm.SENSORS_PRESENT
        enabled = tm.SENSORS_PRESENT
        if self.flavour is Flavour.ARDUPILOT and not self.tuning.fence_enabled:
            # AC_Fence: present (fence types configured), not enabled, not failed (healthy).
            enabled &= ~tm.GEOFENCE_BIT
        if not gps:
            health &= ~(tm.GPS_BIT | tm.PREARM_BIT)
        if self.battery.soc < 0.15:
            health &= ~(tm.BATTERY_BIT | tm.PREARM_BIT)
        status = CRITICAL if self.failsafe else ACTIVE if self.armed else STANDBY
        lat, lon, alt = (kin.lat, kin.lon, kin.alt_amsl) if gps else (0.0, 0.0, 0.0)
        return tm.VehicleSnapshot(
            time_boot_ms=self._boot_ms(now),
            time_unix_usec=self._utc_usec(now),
            custom_mode=self.codec.custom_mode(self.mode),
            base_mode=self.codec.base_mode(self.mode, self.armed),
            system_status=status,
            autopilot=self.codec.autopilot,
            ned=(px - hx, py - hy, -(pz - hz)),
            vel_ned=(vx, vy, -vz),
            lat=lat,
            lon=lon,
            alt_amsl=alt,
            alt_rel=pz - hz,
            roll=roll,
            pitch=pitch,
            yaw=self.yaw,
            rates=(0.0, 0.0, self.yaw_rate),
            gps_fix=(6 if gps else 1),
            sensors_health=health,
            sensors_enabled=enabled,
            voltage=self.battery.voltage,
            current=self.battery.current,
            remaining=self.battery.soc,
            consumed_mah=self.battery.consumed_mah,
            cells=self.config.cells,
            landed_state=self.landed_state(),
            home_lat=self.home_geo[0],
            home_lon=self.home_geo[1],
            home_alt=self.home_geo[2],
            led_rgb=self.led_rgb,
            ekf_flags=tm.EKF_CONVERGED if self.positioned(now) else tm.EKF_WAITING_GNSS,
        )

    def _utc_usec(self, now: float) -> int:
        """UTC [µs] as the vehicle reports it (SYSTEM_TIME): exact, or from the GNSS
        (``gnss_clock``): 0 before a fix, then ``gnss_time_lag_s`` behind."""
        cfg = self.config
        if not cfg.gnss_clock:
            return int((self.unix_epoch + now) * 1e6)
        if not self.gps_ok(now):
            return 0
        return int((self.unix_epoch + now - cfg.gnss_time_lag_s) * 1e6)

    def offers(self, msg_id: int) -> bool:
        """Whether this flavour has ``msg_id`` (the other's estimator report: no)."""
        other = tm.PX4_ONLY if self.flavour is Flavour.ARDUPILOT else tm.ARDUPILOT_ONLY
        return msg_id not in other

    def build(self, msg_id: int, snap: tm.VehicleSnapshot | None = None) -> tm.WireMessage | None:
        """One message by id (REQUEST_MESSAGE), or None when this vehicle cannot send it."""
        if not self.offers(msg_id):
            return None
        s = snap or self.snapshot()
        if msg_id == tm.AUTOPILOT_VERSION:
            return tm.autopilot_version(s, self.sysid, self.flavour is Flavour.PX4)
        if msg_id == tm.PROTOCOL_VERSION:  # PX4 has it; ArduPilot answers UNSUPPORTED
            return tm.protocol_version() if self.flavour is Flavour.PX4 else None
        builder = tm.BUILDERS.get(msg_id)
        return builder(s) if builder is not None else None

    def telemetry(self, now: float, link: int) -> list[tm.WireMessage]:
        """Streamed messages due on ``link`` at ``now``."""
        return self.telemetry_links(now, (link,))[0]

    def _boot_ms(self, now: float) -> int:
        # Rounded, not truncated: a sample at 0.06 s (a float sum of 20 ms sub-ticks,
        # 0.0599999…) is stamped 60 ms, so 50 Hz samples are 20 ms apart, never 19 then 21.
        return round((now - self.boot_time) * 1000)

    def telemetry_links(self, now: float, links: tuple[int, ...]) -> list[list[tm.WireMessage]]:
        """Streamed messages due on each of ``links`` at ``now``."""
        return self.build_links(now, self.due_links(now, links))

    def due_links(
        self, now: float, links: tuple[int, ...], faster_than: float = 0.0
    ) -> list[list[int]]:
        """Message ids due on each of ``links`` at ``now`` (see StreamSchedule.due)."""
        return [self.schedules[k].due(now, faster_than) for k in links]

    def build_links(self, now: float, dues: list[list[int]]) -> list[list[tm.WireMessage]]:
        """The messages for ``dues`` (from :meth:`due_links`), from the state last observed,
        stamped ``now`` (its time); one snapshot, each message built once."""
        if not any(dues):
            return [[] for _ in dues]
        self._now = now
        if not self.positioned(now):
            dues = [[m for m in due if m not in tm.POSITION_MESSAGES] for due in dues]
            if not any(dues):
                return [[] for _ in dues]
        if all(mid == tm.LOCAL_POSITION_NED for due in dues for mid in due):
            # Most ticks send only the position stream: no full snapshot for it.
            ms, ned, vel_ned = self._position(now)
            lpn = tm.local_position(ms, ned, vel_ned)
            return [[lpn] * len(due) for due in dues]
        snap = self.snapshot()
        built: dict[int, tm.WireMessage] = {}
        out: list[list[tm.WireMessage]] = []
        for due in dues:
            msgs = []
            for mid in due:
                m = built.get(mid)
                if m is None and mid == tm.LOCAL_POSITION_NED:
                    m = built[mid] = tm.local_position(*self._position(now))
                elif m is None:
                    m = built[mid] = tm.BUILDERS[mid](snap)
                msgs.append(m)
            out.append(msgs)
        return out
