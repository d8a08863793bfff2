"""What the MAVSDK back end does with the telemetry MAVSDK hands it.

:class:`MavsdkFeed` is the receive half of :class:`~companion.mavsdk_fc.MavsdkAutopilot`:
the Telemetry plugin's subscriptions (position and velocity NED, armed, flight mode,
landed state, battery, health, home) and the messages taken from MavlinkDirect
(HEARTBEAT, SYSTEM_TIME, TIMESYNC, EKF_STATUS_REPORT, ESTIMATOR_STATUS, GPS_RAW_INT,
PARAM_VALUE), applied to the :class:`~companion.autopilot.Telemetry`, the parameter
reads and the TIMESYNC requests.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

from companion.autopilot import LINK_TIMEOUT_S, MAV_TYPE_ONBOARD_CONTROLLER, Telemetry
from companion.fc_requests import PARAM_TYPE_REAL32, ParamClient, TimesyncRequests

__all__ = ["LINK_TIMEOUT_S", "MavsdkFeed", "mode_name"]

MAV_TYPE_GCS = 6
# mavsdk.plugins.telemetry.FlightMode values → the flavour-neutral names of Telemetry.mode
# (MANUAL, ALTCTL, POSCTL, ACRO, STABILIZED, RATTITUDE: a pilot's stick modes, "manual").
# MAVSDK decodes the autopilot's mode numbers itself, for either flavour.
_MODES = {7: "guided", 3: "hold", 6: "land", 5: "rtl", 2: "takeoff"} | dict.fromkeys(
    range(9, 15), "manual"
)
_LANDED = {1: True, 2: False, 3: False, 4: False}  # LandedState; 0 (unknown) → None


def mode_name(flight_mode: int) -> str:
    """MAVSDK ``FlightMode`` → "guided" / "hold" / "land" / "rtl" / "takeoff" / "manual" /
    "other"."""
    return _MODES.get(int(flight_mode), "other")


class MavsdkFeed:
    """The receive half of the MAVSDK back end (a mixin: the attributes below are the
    back end's)."""

    sysid: int
    telemetry: Telemetry
    _offboard: bool
    _mono: Callable[[], float]
    _wall: Callable[[], float]
    _params: ParamClient
    _syncs: TimesyncRequests

    def on_position_velocity(self, pv: Any) -> None:
        """MAVSDK's PositionVelocityNed update: the local position and velocity."""
        t = self.telemetry
        p, v = pv.position, pv.velocity
        now = self._mono()
        # The position stream is life too (with the heartbeat): after a silence of both
        # the old reports are forgotten.
        t.heard(now, LINK_TIMEOUT_S)
        # MAVSDK gives no sample time: the arrival time stands in (stamp None).
        t.record_position(
            (p.north_m, p.east_m, p.down_m), (v.north_m_s, v.east_m_s, v.down_m_s), now
        )

    def _on_armed(self, armed: bool) -> None:
        self.telemetry.armed = bool(armed)

    def _on_mode(self, mode: Any) -> None:
        self.telemetry.mode = mode_name(mode)
        if self.telemetry.mode != "guided":
            self._offboard = False

    def on_landed_state(self, state: Any) -> None:
        """MAVSDK's LandedState update: on the ground or in the air."""
        self.telemetry.landed = _LANDED.get(int(state))

    def _on_battery(self, b: Any) -> None:
        r = b.remaining_percent
        if math.isfinite(r) and r >= 0:
            self.telemetry.battery = r / 100.0

    def _on_health(self, h: Any) -> None:
        self.telemetry.gps_ok = bool(h.is_global_position_ok and h.is_local_position_ok)

    def _on_direct(self, m: Any) -> None:
        """A message from MavlinkDirect (fields as JSON): the autopilot's own (its system
        id, component 1) HEARTBEAT, SYSTEM_TIME, TIMESYNC, EKF_STATUS_REPORT,
        ESTIMATOR_STATUS, GPS_RAW_INT, PARAM_VALUE."""
        if m.system_id != self.sysid or m.component_id != 1:
            return
        try:
            f = json.loads(m.fields_json)
        except ValueError:
            return
        t = self.telemetry
        name = m.message_name
        if name == "HEARTBEAT":
            if f.get("type") in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER):
                return
            t.heard(self._mono(), LINK_TIMEOUT_S)  # after a silence: old reports forgotten
        elif name == "SYSTEM_TIME":
            usec = int(f.get("time_unix_usec", 0))
            if usec > 0:
                t.record_fc_time(usec * 1e-6, self._wall(), int(f["time_boot_ms"]) * 1e-3)
        elif name == "TIMESYNC":
            tc1, ts1 = int(f.get("tc1", 0)), int(f.get("ts1", 0))
            sent = self._syncs.answered(ts1) if tc1 else None
            if sent is not None:
                t.record_timesync(sent, tc1 * 1e-9, self._wall())
        elif name == "EKF_STATUS_REPORT":
            t.ekf_flags = int(f["flags"])
        elif name == "ESTIMATOR_STATUS":
            t.estimator_flags = int(f["flags"])
        elif name == "GPS_RAW_INT":
            t.gps_fix = int(f["fix_type"])
        elif name == "PARAM_VALUE":
            pid = str(f.get("param_id", "")).rstrip("\x00")
            ptype = int(f.get("param_type", PARAM_TYPE_REAL32))
            self._params.on_value(pid, float(f["param_value"]), ptype)

    def _on_home(self, home: Any) -> None:
        if math.isfinite(home.absolute_altitude_m):
            self.telemetry.home_amsl = float(home.absolute_altitude_m)
            self.telemetry.record_geo(
                float(home.latitude_deg),
                float(home.longitude_deg),
                float(home.absolute_altitude_m),
                home=True,
            )
