"""The flight-state machine of a simulated vehicle, and its control step.

:class:`FlightControl` changes the vehicle's flight state (arming, modes, takeoff,
reposition, setpoints; the failsafes) and turns it into the plant's velocity
setpoint (:meth:`FlightControl.control`). Each transition is as PX4 or ArduPilot
makes it, by ``flavour``. Times are simulated seconds; positions are in the fleet's
local frame (x north, y east, z up) [m].
"""

from __future__ import annotations

import math

from shared.autopilot_modes import Flavour, Mode
from shared.frames import Vec3
from shared.geodesy import geodetic_to_local
from sim.sitl import guidance as gd
from sim.sitl import params as pm
from sim.sitl.codes import ACCEPTED, DENIED, FAILED, INT32_MAX, UNSUPPORTED, param_int
from sim.sitl.inbound import CommandIn, SetpointIn
from sim.sitl.setpoints import Setpoint, alt_to_amsl, interpret
from sim.sitl.state import ZERO, Kinematics, VehicleState

__all__ = ["FlightControl"]

G = 9.80665
# Modes that fly on the estimate's position: refused (and no arming in them) without one.
_NEEDS_POSITION = frozenset(
    (Mode.GUIDED, Mode.HOLD, Mode.BRAKE, Mode.RTL, Mode.POSCTL, Mode.TAKEOFF, Mode.MISSION)
)


class FlightControl(VehicleState):
    """Arming, modes, takeoff, reposition, setpoints and failsafes; the control step."""

    # ---- transitions -------------------------------------------------------------------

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
            rel = t.takeoff_alt if not math.isfinite(alt_param) else alt_param - self.home_geo[2]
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
            if math.isfinite(alt_param) and alt_param <= self._kin.pos[2] - home_z:
                return FAILED
            rel = alt_param if math.isfinite(alt_param) else t.takeoff_alt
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
        elif not c.is_int and math.isfinite(p[4]) and math.isfinite(p[5]):
            lat, lon = p[4], p[5]
        else:
            lat = lon = math.nan
        if not px4 and math.isfinite(lat) and not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
            # ArduCopter (handle_command_int_do_reposition; COMMAND_LONG is converted to it):
            # check_latlng fails → DENIED, nothing changes.
            return DENIED
        if math.isfinite(lat):
            alt = (
                self.origin.alt + z
                if not math.isfinite(p[6])
                else alt_to_amsl(p[6], c.frame, self.home_geo[2])
            )
            loc = geodetic_to_local(self.origin, lat, lon, alt)
            x, y, z = float(loc[0]), float(loc[1]), float(loc[2])
        elif px4 and math.isfinite(p[6]):  # PX4 (Navigator): the altitude applies on its own
            z = alt_to_amsl(p[6], c.frame, self.home_geo[2]) - self.origin.alt
        if px4:  # PX4: hold (AUTO.LOITER) at the new position
            self.failsafe = ""  # an operator's mode change ends a failsafe
            self._enter(Mode.HOLD, now)
            self._target = (x, y, z)
            return ACCEPTED
        # ArduCopter: a guided target; outside GUIDED only with the change-mode flag (bit 0).
        if self.mode is not Mode.GUIDED:
            if not param_int(p[1]) & 1:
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

    # ---- control -----------------------------------------------------------------------

    def control(self, now: float, dt: float, kin: Kinematics) -> Vec3:
        """Advance the autopilot by ``dt`` at ``now`` and give the plant's velocity setpoint."""
        self._kin = kin
        self._now = now
        self.accel_ff = ZERO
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
