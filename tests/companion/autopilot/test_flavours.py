"""The flavour classes and the one mode table the agent's back ends and the SITL share."""

from __future__ import annotations

import math

import pytest

from companion.autopilot import GNSS_CLOCK_LAG_S, LIMIT_PARAMS, Flavour
from companion.autopilot_flavours import (
    ARDUPILOT,
    PX4,
    UNKNOWN,
    flavour_from_mavsdk,
    flavour_of,
)
from shared.autopilot_modes import Mode, codec_for, flavour_from_heartbeat
from shared.mavlink_dialect import mav

# ArduCopter custom_mode → what the agent reads (its stick modes "manual", BRAKE the hold).
APM_ROLES = {4: "guided", 17: "hold", 6: "rtl", 9: "land", 3: "other", 7: "other"}
APM_ROLES |= dict.fromkeys((0, 1, 2, 5, 11, 13, 14, 15, 16, 22, 24, 28), "manual")
# PX4 (main, sub) → what the agent reads.
PX4_ROLES = {(6, 0): "guided", (6, 3): "guided", (4, 3): "hold", (4, 5): "rtl"}
PX4_ROLES |= {(4, 6): "land", (4, 2): "takeoff", (4, 4): "other", (4, 7): "other", (9, 0): "other"}
PX4_ROLES |= {(m, 0): "manual" for m in (1, 2, 3, 5, 7, 8)}


@pytest.mark.parametrize(("custom", "role"), sorted(APM_ROLES.items()))
def test_ardupilot_modes_read_as_the_agent_needs(custom: int, role: str) -> None:
    assert flavour_of(Flavour.ARDUPILOT).decode_mode(custom) == role


@pytest.mark.parametrize(("main_sub", "role"), sorted(PX4_ROLES.items()))
def test_px4_modes_read_as_the_agent_needs(main_sub: tuple[int, int], role: str) -> None:
    main, sub = main_sub
    assert flavour_of(Flavour.PX4).decode_mode(main << 16 | sub << 24) == role


def test_an_unknown_autopilots_modes_read_other() -> None:
    assert flavour_of(None) is UNKNOWN
    assert {UNKNOWN.decode_mode(c) for c in (0, 4, 17, 6 << 16)} == {"other"}


@pytest.mark.parametrize("flavour", [Flavour.ARDUPILOT, Flavour.PX4])
def test_what_the_sitl_reports_the_agent_reads_back(flavour: Flavour) -> None:
    codec, fl = codec_for(flavour), flavour_of(flavour)
    assert fl.decode_mode(codec.custom_mode(Mode.GUIDED)) == "guided"
    assert fl.decode_mode(codec.custom_mode(fl.hold_mode)) == "hold"
    assert fl.decode_mode(codec.custom_mode(Mode.LAND)) == "land"
    assert fl.decode_mode(codec.custom_mode(Mode.RTL)) == "rtl"
    assert fl.decode_mode(codec.custom_mode(Mode.POSCTL)) == "manual"
    # and what the agent asks for, the SITL decodes to the mode it meant
    for mode in (fl.guided_mode, fl.hold_mode, Mode.LAND, Mode.RTL):
        assert codec.decode_do_set_mode(*fl.mode_request(mode)) is mode


def test_mode_requests_in_each_flavours_numbers() -> None:
    assert ARDUPILOT.mode_request(ARDUPILOT.guided_mode) == (1.0, 4.0, 0.0)
    assert ARDUPILOT.mode_request(ARDUPILOT.hold_mode) == (1.0, 17.0, 0.0)  # BRAKE
    assert PX4.mode_request(PX4.guided_mode) == (1.0, 6.0, 0.0)  # OFFBOARD
    assert PX4.mode_request(PX4.hold_mode) == (1.0, 4.0, 3.0)  # AUTO.LOITER
    assert UNKNOWN.mode_request(UNKNOWN.hold_mode) == (1.0, 17.0, 0.0)
    assert ARDUPILOT.arm_mode is Mode.GUIDED
    assert PX4.arm_mode is None
    assert UNKNOWN.arm_mode is None


def test_takeoff_altitude_relative_or_amsl() -> None:
    assert ARDUPILOT.takeoff_params(3.0, 100.0) == (0, 0, 0, 0, 0, 0, 3.0)
    assert UNKNOWN.takeoff_params(3.0, None) == (0, 0, 0, 0, 0, 0, 3.0)
    p = PX4.takeoff_params(3.0, 100.0)
    assert p[6] == 103.0
    assert all(math.isnan(x) for x in p[3:6])
    assert math.isnan(PX4.takeoff_params(3.0, None)[6])  # no home yet: its default


def test_streams_readiness_clock_and_limits_per_flavour() -> None:
    assert ARDUPILOT.estimator_streams == {mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 2.0}
    assert PX4.estimator_streams == {mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0}
    assert UNKNOWN.estimator_streams == {}
    assert ARDUPILOT.estimator_message == "EKF_STATUS_REPORT"
    assert PX4.estimator_message == "ESTIMATOR_STATUS"
    assert ARDUPILOT.fallback_streams
    assert not PX4.fallback_streams
    assert GNSS_CLOCK_LAG_S == {Flavour.ARDUPILOT: 0.25, Flavour.PX4: 0.0}
    assert "WPNAV_ACCEL" in LIMIT_PARAMS[Flavour.ARDUPILOT]
    assert "MPC_ACC_HOR" in LIMIT_PARAMS[Flavour.PX4]


def test_the_flavour_from_the_heartbeat_and_from_mavsdk() -> None:
    assert flavour_from_heartbeat(mav.MAV_AUTOPILOT_ARDUPILOTMEGA) is Flavour.ARDUPILOT
    assert flavour_from_heartbeat(mav.MAV_AUTOPILOT_PX4) is Flavour.PX4
    assert flavour_from_heartbeat(mav.MAV_AUTOPILOT_GENERIC) is None
    assert flavour_from_mavsdk(1) is Flavour.PX4
    assert flavour_from_mavsdk(2) is Flavour.ARDUPILOT
    assert flavour_from_mavsdk(0) is None
