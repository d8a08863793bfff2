"""Known answers for the inbound decode: each message the vehicle acts on, as a typed value."""

from __future__ import annotations

import math
from typing import Any

import pytest

from shared.mavlink_dialect import mav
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
    decode,
)

GCS, COMP = 255, 190


def wire(msg: Any) -> Any:
    """``msg`` as a vehicle receives it: packed by a GCS (255/190), parsed back."""
    tx: Any = mav.MAVLink(None, srcSystem=GCS, srcComponent=COMP)
    rx: Any = mav.MAVLink(None)
    (m,) = rx.parse_buffer(msg.pack(tx))
    return m


def ftp_payload(seq: int, session: int, opcode: int) -> list[int]:
    return [seq & 0xFF, seq >> 8, session, opcode] + [0] * 247


# x y z, vx vy vz, afx afy afz, yaw, yaw_rate as the setpoints below carry them
LOCAL_FIELDS = (1.0, 2.0, -3.0, 0.5, -0.5, 0.25, 0.0, 0.0, 0.0, 1.5, 0.0)
GLOBAL_FIELDS = (473977000.0, 85000.0, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

CASES: list[tuple[Any, Inbound | None]] = [
    (
        mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
        GcsHeartbeat(GCS, COMP, 0, 0, 6),
    ),
    (
        mav.MAVLink_command_long_message(3, 1, 400, 2, 1.0, 21196.0, 0, 0, 0, 0, 7.5),
        CommandIn(GCS, COMP, 3, 1, 400, (1.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 7.5), 2, False, 0),
    ),
    (
        mav.MAVLink_command_int_message(
            3, 1, 6, 192, 0, 0, -1.0, 1.0, 0, 0, 473977000, 85000, 12.5
        ),
        CommandIn(
            GCS, COMP, 3, 1, 192, (-1.0, 1.0, 0.0, 0.0, 473977000.0, 85000.0, 12.5), 0, True, 6
        ),
    ),
    (
        mav.MAVLink_set_mode_message(3, 1, 4),
        SetModeIn(GCS, COMP, 3, 0, 1, 4),
    ),
    (
        mav.MAVLink_set_position_target_local_ned_message(
            0, 3, 1, 1, 0x0DF8, 1.0, 2.0, -3.0, 0.5, -0.5, 0.25, 0.0, 0.0, 0.0, 1.5, 0.0
        ),
        SetpointIn(GCS, COMP, 3, 1, False, 1, 0x0DF8, *LOCAL_FIELDS),
    ),
    (
        mav.MAVLink_set_position_target_global_int_message(
            0, 3, 1, 6, 0x0FF8, 473977000, 85000, 20.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0
        ),
        SetpointIn(GCS, COMP, 3, 1, True, 6, 0x0FF8, *GLOBAL_FIELDS),
    ),
    (
        mav.MAVLink_param_request_read_message(3, 1, b"MPC_XY_VEL_MAX", -1),
        ParamIn(GCS, COMP, 3, 1, "read", "MPC_XY_VEL_MAX", -1, math.nan),
    ),
    (
        mav.MAVLink_param_set_message(3, 1, b"RTL_ALT", 1500.0, mav.MAV_PARAM_TYPE_INT32),
        ParamIn(GCS, COMP, 3, 1, "set", "RTL_ALT", -1, 1500.0, mav.MAV_PARAM_TYPE_INT32),
    ),
    (
        mav.MAVLink_mission_count_message(3, 1, 4, 1),
        MissionIn(GCS, COMP, 3, 1, "count", 1, 4),
    ),
    (
        mav.MAVLink_mission_request_int_message(3, 1, 0, 0),
        MissionIn(GCS, COMP, 3, 1, "request", 0, 0),
    ),
    (
        mav.MAVLink_mission_ack_message(3, 1, 0, 0),
        MissionIn(GCS, COMP, 3, 1, "ack", 0, 0),
    ),
    (
        mav.MAVLink_timesync_message(0, 123456789),
        TimesyncIn(GCS, COMP, 0, 0, 0, 123456789),
    ),
    (
        mav.MAVLink_ping_message(42, 7, 0, 0),
        PingIn(GCS, COMP, 0, 0, 42, 7),
    ),
    (
        mav.MAVLink_led_control_message(3, 1, 0, 255, 3, [10, 20, 30] + [0] * 21),
        LedControlIn(GCS, COMP, 3, 1, 0, 255, bytes((10, 20, 30))),
    ),
    (
        mav.MAVLink_file_transfer_protocol_message(0, 3, 1, ftp_payload(0x1234, 2, 4)),
        FtpIn(GCS, COMP, 3, 1, 0x1234, 2, 4),
    ),
    (
        mav.MAVLink_request_data_stream_message(3, 1, 6, 10, 1),
        RequestStreamIn(GCS, COMP, 3, 1, 6, 10, True),
    ),
    (mav.MAVLink_system_time_message(0, 0), None),  # not acted on: ignored
]


def same(got: Inbound | None, want: Inbound | None) -> bool:
    """Equal, NaN equal to NaN (a PARAM_REQUEST_* carries no value)."""
    if got is None or want is None:
        return got is want
    if type(got) is not type(want):
        return False
    a, b = vars(got), vars(want)
    return a.keys() == b.keys() and all(
        a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
        for k in a
    )


@pytest.mark.parametrize(("msg", "want"), CASES, ids=lambda c: type(c).__name__)
def test_decode_known_answers(msg: Any, want: Inbound | None) -> None:
    got = decode(wire(msg))
    assert same(got, want), got


def test_param_request_list_and_mission_kinds() -> None:
    got = decode(wire(mav.MAVLink_param_request_list_message(3, 1)))
    assert isinstance(got, ParamIn)
    assert (got.kind, got.name, got.index, got.target_system) == ("list", "", -1, 3)
    assert math.isnan(got.value)
    kinds = {
        "list": mav.MAVLink_mission_request_list_message(3, 1, 0),
        "clear": mav.MAVLink_mission_clear_all_message(3, 1, 0),
        "request": mav.MAVLink_mission_request_message(3, 1, 2, 0),
    }
    for kind, msg in kinds.items():
        m = decode(wire(msg))
        assert isinstance(m, MissionIn)
        assert (m.kind, m.target_system, m.target_component) == (kind, 3, 1)


def test_a_short_ftp_payload_is_ignored() -> None:
    m = wire(mav.MAVLink_file_transfer_protocol_message(0, 3, 1, ftp_payload(1, 0, 4)))
    m.payload = m.payload[:3]
    assert decode(m) is None
