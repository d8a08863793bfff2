"""The MAVLink enum values a simulated vehicle reads in commands and answers with.

Plain ints, as they travel in COMMAND_LONG / COMMAND_INT and COMMAND_ACK; the names
follow common.xml (MAV_RESULT, MAV_CMD, MAV_LANDED_STATE, MAV_STATE, MAV_MISSION_RESULT).
"""

from __future__ import annotations

import math

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_CMD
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
# MAV_LANDED_STATE
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 1, 2, 3, 4
# MAV_STATE
STANDBY, ACTIVE, CRITICAL = 3, 4, 5
# MAV_MISSION_RESULT
MISSION_ACCEPTED, MISSION_UNSUPPORTED = 0, 3


def param_int(v: float) -> int:
    """A float command parameter as an int; -1 for NaN/inf (never matches a real value)."""
    return int(v) if math.isfinite(v) and abs(v) < 2**53 else -1
