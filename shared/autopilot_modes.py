"""Flight modes: one flavour-neutral set, encoded as ArduCopter or PX4 encode them.

The one table of autopilot modes: the SITL encodes its vehicle's mode with it and
decodes mode requests; the agent's back ends decode HEARTBEAT.custom_mode into the
role the agent reads (:meth:`ModeCodec.role`) and build their DO_SET_MODE requests
(:meth:`ModeCodec.set_mode_params`). Pure: no I/O.

ArduCopter puts its mode number in ``custom_mode`` (STABILIZE 0, ALT_HOLD 2, AUTO 3,
GUIDED 4, LOITER 5, RTL 6, LAND 9, POSHOLD 16, BRAKE 17). PX4 packs
``custom_mode = main << 16 | sub << 24`` (main MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4,
OFFBOARD 6, STABILIZED 7; AUTO sub TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = [
    "CUSTOM_MODE_ENABLED",
    "Flavour",
    "Mode",
    "ModeCodec",
    "codec_for",
    "flavour_from_heartbeat",
]

# MAV_MODE_FLAG bits.
CUSTOM_MODE_ENABLED = 1
AUTO_ENABLED = 4
GUIDED_ENABLED = 8
STABILIZE_ENABLED = 16
MANUAL_INPUT_ENABLED = 64
SAFETY_ARMED = 128

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


class Flavour(enum.StrEnum):
    """Which autopilot: the one the agent talks to, or the one the SITL pretends to be."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


class Mode(enum.Enum):
    """Flavour-neutral flight modes; the vehicle behaviour keys on these."""

    MANUAL = "manual"
    ALTCTL = "altctl"
    POSCTL = "posctl"
    HOLD = "hold"
    BRAKE = "brake"
    GUIDED = "guided"  # ArduCopter GUIDED, PX4 OFFBOARD
    TAKEOFF = "takeoff"  # PX4 AUTO.TAKEOFF; ArduCopter takes off inside GUIDED
    LAND = "land"
    RTL = "rtl"
    MISSION = "mission"


_APM: dict[Mode, int] = {
    Mode.MANUAL: 0,
    Mode.ALTCTL: 2,
    Mode.MISSION: 3,
    Mode.GUIDED: 4,
    Mode.HOLD: 5,
    Mode.RTL: 6,
    Mode.LAND: 9,
    Mode.POSCTL: 16,
    Mode.BRAKE: 17,
}
_APM_NAMES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL"}
_APM_NAMES |= {9: "LAND", 16: "POSHOLD", 17: "BRAKE"}

_PX4: dict[Mode, tuple[int, int]] = {
    Mode.MANUAL: (1, 0),
    Mode.ALTCTL: (2, 0),
    Mode.POSCTL: (3, 0),
    Mode.TAKEOFF: (4, 2),
    Mode.HOLD: (4, 3),
    Mode.MISSION: (4, 4),
    Mode.RTL: (4, 5),
    Mode.LAND: (4, 6),
    Mode.GUIDED: (6, 0),
}
_PX4_NAMES = {(1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 2): "AUTO.TAKEOFF"}
_PX4_NAMES |= {(4, 3): "AUTO.LOITER", (4, 4): "AUTO.MISSION", (4, 5): "AUTO.RTL"}
_PX4_NAMES |= {(4, 6): "AUTO.LAND", (6, 0): "OFFBOARD"}

# The modes a pilot flies on the sticks, which neither the agent nor an autopilot
# failsafe ever selects: found in one, the autopilot was taken over by a pilot.
# ArduCopter STABILIZE, ACRO, ALT_HOLD, LOITER, DRIFT, SPORT, FLIP, AUTOTUNE, POSHOLD,
# FLOWHOLD, ZIGZAG, TURTLE (the agent's hold is BRAKE); PX4 main modes MANUAL, ALTCTL,
# POSCTL (and its ORBIT), ACRO, STABILIZED, RATTITUDE.
_APM_PILOT = frozenset((0, 1, 2, 5, 11, 13, 14, 15, 16, 22, 24, 28))
_PX4_PILOT_MAIN = frozenset((1, 2, 3, 5, 7, 8))
# Mode → the role the agent reads in Telemetry.mode, per flavour (the others: "other").
# ArduCopter's LOITER (Mode.HOLD) is a pilot's mode; its BRAKE is the agent's hold.
_APM_ROLES = {Mode.GUIDED: "guided", Mode.BRAKE: "hold", Mode.RTL: "rtl", Mode.LAND: "land"}
_PX4_ROLES = {Mode.GUIDED: "guided", Mode.HOLD: "hold", Mode.RTL: "rtl", Mode.LAND: "land"}
_PX4_ROLES[Mode.TAKEOFF] = "takeoff"


def flavour_from_heartbeat(autopilot: int) -> Flavour | None:
    """HEARTBEAT.autopilot (MAV_AUTOPILOT) → flavour; None for anything else."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Flavour.ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        return Flavour.PX4
    return None


@dataclass(frozen=True)
class ModeCodec:
    """Encode/decode modes the way one autopilot flavour does on the wire."""

    flavour: Flavour

    @property
    def autopilot(self) -> int:
        """HEARTBEAT.autopilot (MAV_AUTOPILOT)."""
        if self.flavour is Flavour.PX4:
            return MAV_AUTOPILOT_PX4
        return MAV_AUTOPILOT_ARDUPILOTMEGA

    def custom_mode(self, mode: Mode) -> int:
        if self.flavour is Flavour.ARDUPILOT:
            return _APM[Mode.GUIDED if mode is Mode.TAKEOFF else mode]
        main, sub = _PX4[Mode.HOLD if mode is Mode.BRAKE else mode]
        return main << 16 | sub << 24

    def base_mode(self, mode: Mode, armed: bool) -> int:
        flags = CUSTOM_MODE_ENABLED | STABILIZE_ENABLED
        if self.flavour is Flavour.ARDUPILOT:
            flags |= MANUAL_INPUT_ENABLED
            if mode in (Mode.GUIDED, Mode.TAKEOFF, Mode.MISSION, Mode.RTL, Mode.HOLD):
                flags |= GUIDED_ENABLED
        elif mode not in (Mode.MANUAL, Mode.ALTCTL):
            flags |= GUIDED_ENABLED | (AUTO_ENABLED if mode is not Mode.POSCTL else 0)
        return flags | (SAFETY_ARMED if armed else 0)

    def name(self, mode: Mode) -> str:
        """The autopilot's own name for a mode (as MAVProxy prints it)."""
        if self.flavour is Flavour.ARDUPILOT:
            return _APM_NAMES[self.custom_mode(mode)]
        c = self.custom_mode(mode)
        return _PX4_NAMES[((c >> 16) & 0xFF, (c >> 24) & 0xFF)]

    def decode_custom(self, custom_mode: int) -> Mode | None:
        """SET_MODE.custom_mode → mode, or None when this flavour has no such mode."""
        if self.flavour is Flavour.ARDUPILOT:
            return next((m for m, n in _APM.items() if n == custom_mode), None)
        return self.decode_px4((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    def decode_px4(self, main: int, sub: int) -> Mode | None:
        if main == 7:  # STABILIZED behaves as MANUAL here
            main = 1
        if main != 4:
            sub = 0
        return next((m for m, ms in _PX4.items() if ms == (main, sub)), None)

    def role(self, custom_mode: int) -> str:
        """HEARTBEAT.custom_mode → what the agent reads: "guided" / "hold" / "land" /
        "rtl" / "takeoff" / "manual" (a pilot's stick mode) / "other"."""
        if self.flavour is Flavour.ARDUPILOT:
            if custom_mode in _APM_PILOT:
                return "manual"
            mode = self.decode_custom(custom_mode)
            return _APM_ROLES.get(mode, "other") if mode is not None else "other"
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main in _PX4_PILOT_MAIN:
            return "manual"
        mode = self.decode_px4(main, sub)
        return _PX4_ROLES.get(mode, "other") if mode is not None else "other"

    def set_mode_params(self, mode: Mode) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..3 that request ``mode``: CUSTOM_MODE_ENABLED and
        the custom mode (ArduPilot: its number, 0), (PX4: main and sub mode)."""
        c = self.custom_mode(mode)
        if self.flavour is Flavour.ARDUPILOT:
            return (float(CUSTOM_MODE_ENABLED), float(c), 0.0)
        return (float(CUSTOM_MODE_ENABLED), float((c >> 16) & 0xFF), float((c >> 24) & 0xFF))

    def decode_do_set_mode(self, p1: float, p2: float, p3: float) -> Mode | None:
        """MAV_CMD_DO_SET_MODE params → mode (None: unknown or no CUSTOM_MODE_ENABLED)."""
        if not all(math.isfinite(p) and 0 <= p < 2**32 for p in (p1, p2, p3)):
            return None
        if not int(p1) & CUSTOM_MODE_ENABLED:
            return None
        if self.flavour is Flavour.ARDUPILOT:
            return self.decode_custom(int(p2))
        return self.decode_px4(int(p2), int(p3))


def codec_for(flavour: Flavour | str) -> ModeCodec:
    """The codec of ``flavour`` (a :class:`Flavour` or its value)."""
    return ModeCodec(Flavour(flavour))
