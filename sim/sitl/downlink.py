"""What a simulated vehicle sends: its telemetry snapshot, requested messages, due streams.

:class:`Downlink` reads the vehicle's state into a :class:`~sim.sitl.telemetry.VehicleSnapshot`
and builds the messages due on each link from it (one snapshot a tick, each message
built once). Positions go out as MAVLink's NED around the vehicle's home [m, m/s];
times as ms since boot and UTC µs.
"""

from __future__ import annotations

from shared.autopilot_modes import Flavour
from shared.frames import Vec3
from sim.sitl import guidance as gd
from sim.sitl import telemetry as tm
from sim.sitl.codes import ACTIVE, CRITICAL, STANDBY
from sim.sitl.state import VehicleState

__all__ = ["Downlink"]


class Downlink(VehicleState):
    """The vehicle's outgoing telemetry, built from its state as last observed."""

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
