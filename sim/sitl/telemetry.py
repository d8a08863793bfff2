"""Typed builders for the MAVLink messages a simulated vehicle sends, and their ids.

Builders take plain typed values and return a :class:`WireMessage` — a small
protocol over pymavlink's message objects — so nothing untyped leaks out.
Which of them are streamed, and how often, is :mod:`sim.sitl.streams`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Protocol

from shared.mavlink_dialect import mav
from sim.sitl.fastframe import FastMessage

__all__ = ["BUILDERS", "LED_VALUE_NAME", "VehicleSnapshot", "WireMessage"]

LED_VALUE_NAME = "LED_RGB"

# Message ids.
HEARTBEAT = 0
SYS_STATUS = 1
SYSTEM_TIME = 2
GPS_RAW_INT = 24
ATTITUDE = 30
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
GPS_GLOBAL_ORIGIN = 49
VFR_HUD = 74
EKF_STATUS_REPORT = 193
ESTIMATOR_STATUS = 230
BATTERY_STATUS = 147
AUTOPILOT_VERSION = 148
HOME_POSITION = 242
EXTENDED_SYS_STATE = 245
NAMED_VALUE_INT = 252
PROTOCOL_VERSION = 300

# The estimator's report is one flavour's own: ArduPilot EKF_STATUS_REPORT, PX4
# ESTIMATOR_STATUS (each answers a request for the other's UNSUPPORTED).
ARDUPILOT_ONLY = frozenset((EKF_STATUS_REPORT,))
PX4_ONLY = frozenset((ESTIMATOR_STATUS,))
# Messages that carry the estimate's position: none before the estimator converges.
POSITION_MESSAGES = frozenset((LOCAL_POSITION_NED, GLOBAL_POSITION_INT, HOME_POSITION))

# ESTIMATOR_STATUS_FLAGS (EKF_STATUS_REPORT.flags too), as ArduCopter reports them (measured):
# attitude, horizontal and vertical velocity, vertical position and constant-position mode
# while its EKF waits for GNSS; then attitude, velocities, relative and absolute horizontal
# and vertical position and the predicted horizontal positions.
EKF_WAITING_GNSS = 0xA7
EKF_CONVERGED = 0x33F


# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR).
_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_GEOFENCE
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
)
SENSORS_PRESENT: int = int(_SENSORS | mav.MAV_SYS_STATUS_PREARM_CHECK)
GPS_BIT: int = int(mav.MAV_SYS_STATUS_SENSOR_GPS)
PREARM_BIT: int = int(mav.MAV_SYS_STATUS_PREARM_CHECK)
BATTERY_BIT: int = int(mav.MAV_SYS_STATUS_SENSOR_BATTERY)
GEOFENCE_BIT: int = int(mav.MAV_SYS_STATUS_GEOFENCE)

CAPABILITIES: int = int(
    mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


class WireMessage(Protocol):
    """What the link needs from an outgoing message (pymavlink's MAVLink_message)."""

    def get_type(self) -> str: ...

    def get_msgId(self) -> int: ...

    def pack(self, mav: object, force_mavlink1: bool = False) -> bytes: ...


@dataclass(frozen=True)
class VehicleSnapshot:
    """Everything the telemetry builders read, in MAVLink's units and frames.

    ``ned``/``vel_ned`` relative to the vehicle's home (its EKF origin) [m, m/s];
    lat/lon [deg]; alt AMSL and relative [m]; attitude [rad]; battery [V, A, 0..1].
    """

    time_boot_ms: int
    time_unix_usec: int
    custom_mode: int
    base_mode: int
    system_status: int
    autopilot: int
    ned: tuple[float, float, float]
    vel_ned: tuple[float, float, float]
    lat: float
    lon: float
    alt_amsl: float
    alt_rel: float
    roll: float
    pitch: float
    yaw: float
    rates: tuple[float, float, float]
    gps_fix: int
    sensors_health: int
    voltage: float
    current: float
    remaining: float
    consumed_mah: float
    cells: int
    landed_state: int
    home_lat: float
    home_lon: float
    home_alt: float
    led_rgb: int
    sensors_enabled: int = SENSORS_PRESENT
    ekf_flags: int = EKF_CONVERGED


def _e7(deg: float) -> int:
    return round(deg * 1e7)


def heartbeat(s: VehicleSnapshot) -> WireMessage:
    m: WireMessage = FastMessage(
        mav.MAVLink_heartbeat_message,
        mav.MAV_TYPE_QUADROTOR, s.autopilot, s.base_mode, s.custom_mode, s.system_status, 3,
    )  # fmt: skip
    return m


def sys_status(s: VehicleSnapshot) -> WireMessage:
    m: WireMessage = FastMessage(
        mav.MAVLink_sys_status_message,
        SENSORS_PRESENT, s.sensors_enabled, s.sensors_health, 250,
        int(s.voltage * 1000), int(s.current * 100), round(s.remaining * 100),
        0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    return m


def system_time(s: VehicleSnapshot) -> WireMessage:
    m: WireMessage = FastMessage(mav.MAVLink_system_time_message, s.time_unix_usec, s.time_boot_ms)
    return m


def gps_raw_int(s: VehicleSnapshot) -> WireMessage:
    vn, ve, _ = s.vel_ned
    cog = int(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) if math.hypot(vn, ve) > 0.2 else 0
    m: WireMessage = mav.MAVLink_gps_raw_int_message(
        s.time_unix_usec, s.gps_fix, _e7(s.lat), _e7(s.lon), int(s.alt_amsl * 1000),
        70 if s.gps_fix >= 3 else 9999, 100 if s.gps_fix >= 3 else 9999,
        int(math.hypot(vn, ve) * 100), cog, 16 if s.gps_fix >= 3 else 0,
        int(s.alt_amsl * 1000), 300, 500, 200, 0, 0,
    )  # fmt: skip
    return m


def attitude(s: VehicleSnapshot) -> WireMessage:
    m: WireMessage = FastMessage(
        mav.MAVLink_attitude_message, s.time_boot_ms, s.roll, s.pitch, s.yaw, *s.rates
    )
    return m


def local_position_ned(s: VehicleSnapshot) -> WireMessage:
    return local_position(s.time_boot_ms, s.ned, s.vel_ned)


def local_position(
    time_boot_ms: int, ned: tuple[float, float, float], vel_ned: tuple[float, float, float]
) -> WireMessage:
    """LOCAL_POSITION_NED from its fields (the stream every tick sends; no snapshot)."""
    m: WireMessage = FastMessage(
        mav.MAVLink_local_position_ned_message, time_boot_ms, *ned, *vel_ned
    )
    return m


def global_position_int(s: VehicleSnapshot) -> WireMessage:
    vn, ve, vd = s.vel_ned
    hdg = int(math.degrees(s.yaw) % 360.0 * 100)
    m: WireMessage = FastMessage(
        mav.MAVLink_global_position_int_message,
        s.time_boot_ms, _e7(s.lat), _e7(s.lon), int(s.alt_amsl * 1000), int(s.alt_rel * 1000),
        int(vn * 100), int(ve * 100), int(vd * 100), hdg,
    )  # fmt: skip
    return m


def vfr_hud(s: VehicleSnapshot) -> WireMessage:
    vn, ve, vd = s.vel_ned
    gs = math.hypot(vn, ve)
    hdg = int(math.degrees(s.yaw) % 360.0)
    m: WireMessage = mav.MAVLink_vfr_hud_message(gs, gs, hdg, 0, s.alt_amsl, -vd)
    return m


def battery_status(s: VehicleSnapshot) -> WireMessage:
    cell_mv = int(s.voltage / max(s.cells, 1) * 1000)
    volts = [cell_mv] * s.cells + [65535] * (10 - s.cells)
    m: WireMessage = mav.MAVLink_battery_status_message(
        0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500, volts,
        int(s.current * 100), int(s.consumed_mah), -1, round(s.remaining * 100),
    )  # fmt: skip
    return m


def extended_sys_state(s: VehicleSnapshot) -> WireMessage:
    m: WireMessage = FastMessage(mav.MAVLink_extended_sys_state_message, 0, s.landed_state)
    return m


def home_position(s: VehicleSnapshot) -> WireMessage:
    m: WireMessage = mav.MAVLink_home_position_message(
        _e7(s.home_lat), _e7(s.home_lon), int(s.home_alt * 1000), 0.0, 0.0, 0.0,
        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, s.time_unix_usec,
    )  # fmt: skip
    return m


def gps_global_origin(s: VehicleSnapshot) -> WireMessage:
    m: WireMessage = mav.MAVLink_gps_global_origin_message(
        _e7(s.home_lat), _e7(s.home_lon), int(s.home_alt * 1000), s.time_unix_usec
    )
    return m


def ekf_status_report(s: VehicleSnapshot) -> WireMessage:
    """ArduPilot's EKF_STATUS_REPORT: the flags, and small variances once converged."""
    var = 0.05 if s.ekf_flags == EKF_CONVERGED else 1.0
    m: WireMessage = mav.MAVLink_ekf_status_report_message(s.ekf_flags, var, var, var, var, 0.0)
    return m


def estimator_status(s: VehicleSnapshot) -> WireMessage:
    """PX4's ESTIMATOR_STATUS: the same flags, test ratios well inside their gates."""
    ratio = 0.1 if s.ekf_flags == EKF_CONVERGED else 1.0
    acc = 0.3 if s.ekf_flags == EKF_CONVERGED else 50.0
    m: WireMessage = mav.MAVLink_estimator_status_message(
        s.time_boot_ms * 1000, s.ekf_flags, ratio, ratio, ratio, ratio, 0.0, 0.0, acc, acc
    )
    return m


def led_value(s: VehicleSnapshot) -> WireMessage:
    """The show LED as NAMED_VALUE_INT ``LED_RGB`` = 0xRRGGBB."""
    m: WireMessage = mav.MAVLink_named_value_int_message(
        s.time_boot_ms, LED_VALUE_NAME.encode(), s.led_rgb
    )
    return m


def autopilot_version(s: VehicleSnapshot, sysid: int, px4: bool) -> WireMessage:
    sw = (1 << 24 | 15 << 16 | 0 << 8 | 255) if px4 else (4 << 24 | 5 << 16 | 7 << 8 | 255)
    zero8 = [0] * 8
    m: WireMessage = mav.MAVLink_autopilot_version_message(
        CAPABILITIES, sw, 0, 0, 0, zero8, zero8, zero8, 0x1209, 0x5346, 0x534B0000 + sysid,
        [0] * 18,
    )  # fmt: skip
    return m


def command_ack(
    command: int, result: int, target_system: int, target_component: int
) -> WireMessage:
    m: WireMessage = mav.MAVLink_command_ack_message(
        command, result, 0, 0, target_system, target_component
    )
    return m


def param_value(name: str, value: float, count: int, index: int) -> WireMessage:
    m: WireMessage = mav.MAVLink_param_value_message(
        name.encode(), value, mav.MAV_PARAM_TYPE_REAL32, count, index
    )
    return m


def message_interval(msg_id: int, interval_us: int) -> WireMessage:
    """MESSAGE_INTERVAL: -1 the stream is off, 0 not available, else its interval (µs)."""
    m: WireMessage = mav.MAVLink_message_interval_message(msg_id & 0xFFFF, interval_us)
    return m


def statustext(text: str, severity: int = mav.MAV_SEVERITY_INFO) -> WireMessage:
    """STATUSTEXT (one chunk: at most 50 characters, as the autopilots cut it)."""
    m: WireMessage = mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)
    return m


class _ProtocolVersionMessage(mav.MAVLink_message):  # type: ignore[misc]
    """PROTOCOL_VERSION (id 300, common.xml), which pymavlink's dialects do not generate."""

    id = PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")

    def __init__(self, version: int, min_version: int, max_version: int) -> None:
        mav.MAVLink_message.__init__(self, self.id, self.msgname)
        self.version, self.min_version, self.max_version = version, min_version, max_version

    def pack(self, mav: object, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, *[0] * 16)
        buf: bytes = self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)
        return buf


def protocol_version(s: VehicleSnapshot | None = None) -> WireMessage:
    """PROTOCOL_VERSION as PX4 sends it (MAVLink 2 spoken, 1 understood): QGC asks PX4 for
    it and falls back to MAVLink 1 when it does not come."""
    m: WireMessage = _ProtocolVersionMessage(200, 100, 200)
    return m


def mission_count(target_system: int, target_component: int, mission_type: int) -> WireMessage:
    m: WireMessage = mav.MAVLink_mission_count_message(
        target_system, target_component, 0, mission_type
    )
    return m


def mission_ack(
    target_system: int, target_component: int, result: int, mission_type: int
) -> WireMessage:
    m: WireMessage = mav.MAVLink_mission_ack_message(
        target_system, target_component, result, mission_type
    )
    return m


def timesync(tc1: int, ts1: int) -> WireMessage:
    m: WireMessage = mav.MAVLink_timesync_message(tc1, ts1)
    return m


def ping(time_usec: int, seq: int, target_system: int, target_component: int) -> WireMessage:
    m: WireMessage = mav.MAVLink_ping_message(time_usec, seq, target_system, target_component)
    return m


FTP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10


def ftp_nak(
    seq: int, session: int, req_opcode: int, error: int, target_system: int, target_component: int
) -> WireMessage:
    """A FILE_TRANSFER_PROTOCOL NAK (so GCSs fall back to the parameter protocol at once)."""
    seq = (seq + 1) & 0xFFFF
    payload = [seq & 0xFF, seq >> 8, session, FTP_NAK, 1, req_opcode, 0, 0, 0, 0, 0, 0, error]
    payload += [0] * (251 - len(payload))
    m: WireMessage = mav.MAVLink_file_transfer_protocol_message(
        0, target_system, target_component, payload
    )
    return m


BUILDERS = {
    HEARTBEAT: heartbeat,
    SYS_STATUS: sys_status,
    SYSTEM_TIME: system_time,
    GPS_RAW_INT: gps_raw_int,
    ATTITUDE: attitude,
    LOCAL_POSITION_NED: local_position_ned,
    GLOBAL_POSITION_INT: global_position_int,
    VFR_HUD: vfr_hud,
    BATTERY_STATUS: battery_status,
    EXTENDED_SYS_STATE: extended_sys_state,
    HOME_POSITION: home_position,
    GPS_GLOBAL_ORIGIN: gps_global_origin,
    NAMED_VALUE_INT: led_value,
    EKF_STATUS_REPORT: ekf_status_report,
    ESTIMATOR_STATUS: estimator_status,
}
