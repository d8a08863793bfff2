"""What differs between ArduPilot and PX4 for the agent, behind one interface.

Each flavour says how its modes read and are requested (through the one mode table,
:mod:`shared.autopilot_modes`), how a takeoff is asked for, which estimator message
tells its readiness, which guided/offboard limits it reads and applies, how late its
UTC may run, and which stream fallback it takes. The back ends (``companion.pymavlink_fc``,
``companion.mavsdk_fc``) ask :func:`flavour_of` and never branch on a flavour
themselves. An autopilot that names neither flavour in its HEARTBEAT (and no
``--autopilot`` says which) is :data:`UNKNOWN`: its modes read "other" and it is
asked in ArduPilot's mode numbers without ArduPilot's extras. Pure: no I/O.
"""

from __future__ import annotations

import math
from typing import ClassVar

from shared.autopilot_modes import Flavour, Mode, ModeCodec
from shared.control.autopilot import (
    APPLIED_IN_GUIDED,
    ARDUCOPTER_PARAM_NAMES,
    LIMIT_PARAMS,
    PX4_PARAM_NAMES,
)

__all__ = [
    "ARDUPILOT",
    "PX4",
    "UNKNOWN",
    "ArduPilot",
    "AutopilotFlavour",
    "Px4",
    "UnknownAutopilot",
    "flavour_from_mavsdk",
    "flavour_of",
]

Params7 = tuple[float, float, float, float, float, float, float]

# MAVLink ids (common.xml), as numbers: this module loads no MAVLink codec.
MSG_EKF_STATUS_REPORT = 193
MSG_ESTIMATOR_STATUS = 230
MAV_DATA_STREAM_ALL = 0
MAV_DATA_STREAM_POSITION = 6


class AutopilotFlavour:
    """An autopilot flavour as the agent's back ends see it: :class:`ArduPilot`,
    :class:`Px4` or :class:`UnknownAutopilot` (the defaults are the unknown one's)."""

    flavour: Flavour | None = None
    codec = ModeCodec(Flavour.ARDUPILOT)  # the mode numbers requests go out in
    # the mode a guided start flies in, the one the agent's hold asks for
    guided_mode = Mode.GUIDED
    hold_mode = Mode.BRAKE
    # the mode to enter before arming (None: arm in whatever mode it is in)
    arm_mode: Mode | None = None
    # message id → Hz: the estimator's health, which only this flavour knows (a refusal
    # of it is no reason for the REQUEST_DATA_STREAM fallback)
    estimator_streams: ClassVar[dict[int, float]] = {}
    estimator_message = ""  # its name, as the readiness wait reports it
    # (MAV_DATA_STREAM, Hz) asked for with REQUEST_DATA_STREAM when a SET_MESSAGE_INTERVAL
    # rate is refused or unanswered (none: no fallback)
    fallback_streams: tuple[tuple[int, int], ...] = ()
    # How late its UTC (SYSTEM_TIME) may run behind true UTC [s]: see GNSS_CLOCK_LAG_S
    clock_lag_s = 0.0
    params_kind = ""  # shared.control's name for the flavour ("arducopter", "px4")
    design_params: tuple[str, ...] = ()  # the parameters the law is designed from
    mavsdk_type = 0  # mavsdk Autopilot enum value (System.autopilot_type)

    @property
    def limit_params(self) -> dict[str, tuple[str, float]]:
        """The guided/offboard limits: parameter → (what it bounds, its scale to SI)."""
        return LIMIT_PARAMS.get(self.params_kind, {})

    @property
    def applied_limits(self) -> frozenset[str]:
        """The kinds of those limits it applies to a guided / offboard setpoint."""
        return APPLIED_IN_GUIDED.get(self.params_kind, frozenset())

    def decode_mode(self, custom_mode: int) -> str:
        """HEARTBEAT.custom_mode → "guided" / "hold" / "land" / "rtl" / "takeoff" /
        "manual" (a pilot's stick mode) / "other"."""
        return self.codec.role(custom_mode)

    def mode_request(self, mode: Mode) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..3 asking for ``mode``."""
        return self.codec.set_mode_params(mode)

    def takeoff_params(self, rel_alt: float, home_amsl: float | None) -> Params7:
        """MAV_CMD_NAV_TAKEOFF param1..7 for a climb to ``rel_alt`` [m] above home, the home
        at ``home_amsl`` [m AMSL] where known: the altitude relative to home in param7."""
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, rel_alt)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class ArduPilot(AutopilotFlavour):
    """ArduCopter: modes by number, GUIDED entered before arming (it arms for a guided
    takeoff only there), BRAKE as the hold, EKF_STATUS_REPORT for readiness, streams
    through REQUEST_DATA_STREAM where a rate is refused, its UTC up to 250 ms late."""

    flavour = Flavour.ARDUPILOT
    codec = ModeCodec(Flavour.ARDUPILOT)
    arm_mode = Mode.GUIDED
    estimator_streams: ClassVar[dict[int, float]] = {MSG_EKF_STATUS_REPORT: 2.0}
    estimator_message = "EKF_STATUS_REPORT"
    fallback_streams = ((MAV_DATA_STREAM_POSITION, 50), (MAV_DATA_STREAM_ALL, 4))
    # ArduPilot copies the GNSS time into its clock when a fix is processed: 181-214 ms
    # behind on ArduCopter's own SITL (its simulated receiver alone lags 100 ms), and a
    # u-blox at 5-10 Hz is in the same range.
    clock_lag_s = 0.25
    params_kind = "arducopter"
    design_params = ARDUCOPTER_PARAM_NAMES
    mavsdk_type = 2


class Px4(AutopilotFlavour):
    """PX4: modes as main/sub mode, OFFBOARD (once setpoints stream) and AUTO.LOITER as
    the hold, the takeoff altitude AMSL, ESTIMATOR_STATUS for readiness, its UTC
    compensated for the fix's latency."""

    flavour = Flavour.PX4
    codec = ModeCodec(Flavour.PX4)
    hold_mode = Mode.HOLD
    estimator_streams: ClassVar[dict[int, float]] = {MSG_ESTIMATOR_STATUS: 1.0}
    estimator_message = "ESTIMATOR_STATUS"
    params_kind = "px4"
    design_params = PX4_PARAM_NAMES
    mavsdk_type = 1

    def takeoff_params(self, rel_alt: float, home_amsl: float | None) -> Params7:
        """PX4 takes param7 as the altitude AMSL (NaN: its default takeoff altitude) and
        NaN for the yaw and position it should keep."""
        alt = home_amsl + rel_alt if home_amsl is not None else math.nan
        return (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, alt)


class UnknownAutopilot(AutopilotFlavour):
    """An autopilot that named neither flavour: asked in ArduPilot's mode numbers, without
    ArduPilot's extras; its modes are not read (all "other")."""

    def decode_mode(self, custom_mode: int) -> str:
        return "other"


ARDUPILOT = ArduPilot()
PX4 = Px4()
UNKNOWN = UnknownAutopilot()
_BY_FLAVOUR: dict[Flavour, AutopilotFlavour] = {Flavour.ARDUPILOT: ARDUPILOT, Flavour.PX4: PX4}


def flavour_from_mavsdk(autopilot_type: int) -> Flavour | None:
    """MAVSDK's ``System.autopilot_type()`` value → flavour; None for anything else."""
    return next((f for f, b in _BY_FLAVOUR.items() if b.mavsdk_type == autopilot_type), None)


def flavour_of(flavour: Flavour | None) -> AutopilotFlavour:
    """The behaviour of ``flavour`` (None, an autopilot of unknown flavour: :data:`UNKNOWN`)."""
    return _BY_FLAVOUR.get(flavour, UNKNOWN) if flavour is not None else UNKNOWN
