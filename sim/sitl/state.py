"""One simulated vehicle's state: what it is configured as, what it knows, what it flies.

:class:`VehicleState` holds the fields the layers above read and write
(:mod:`sim.sitl.flight` the flight-state machine and control step,
:mod:`sim.sitl.downlink` the telemetry it sends, :mod:`sim.sitl.vehicle` the
messages it takes), and the plain queries on them. No sockets, no clocks read here.

Frames: the fleet's local frame (x north, y east, z up, m) for kinematics; the
vehicle's MAVLink local frame is NED around its own home (its EKF origin), as on
PX4 and ArduPilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from shared.autopilot_modes import Flavour, Mode, ModeCodec
from shared.frames import Vec3
from shared.geodesy import GeoOrigin
from sim.sitl import telemetry as tm
from sim.sitl.battery import Battery, pack_capacity
from sim.sitl.codes import IN_AIR, LANDING, ON_GROUND, TAKING_OFF
from sim.sitl.params import ParamStore, Tuning, default_params, param_ranges
from sim.sitl.setpoints import Setpoint
from sim.sitl.streams import MAX_STREAM_HZ, StreamSchedule

__all__ = ["ZERO", "Kinematics", "Reply", "VehicleConfig", "VehicleState"]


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
    max_stream_hz: float = MAX_STREAM_HZ  # the fastest stream [Hz]: the fleet's sub-tick rate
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


ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass
class VehicleState:
    """The state of one vehicle (system id ``sysid``, component 1) and queries on it."""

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
            StreamSchedule(
                rates,
                rate_scale=self.config.rate_scale,
                phase=self._phase(),
                max_hz=self.config.max_stream_hz,
            )
            for _ in range(self.n_links)
        ]
        self._sp = Setpoint()
        self.accel_ff: Vec3 = ZERO  # the plant's acceleration feed-forward [m/s²], local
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
