"""The hand-framed control-loop messages are pymavlink's bytes, checked both ways."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from companion.mavframe import VELOCITY_TYPE_MASK, decode_local_position, pack_setpoint
from shared.mavlink_dialect import mav

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
vel = st.tuples(f32, f32, f32)


@given(seq=st.integers(0, 255), ms=st.integers(0, 2**32 - 1), v=vel, yaw=f32)
def test_setpoint_is_pymavlink_bytes(
    seq: int, ms: int, v: tuple[float, float, float], yaw: float
) -> None:
    codec = mav.MAVLink(None, srcSystem=7, srcComponent=191)
    codec.seq = seq
    ref = mav.MAVLink_set_position_target_local_ned_message(
        ms, 7, 1, mav.MAV_FRAME_LOCAL_NED, VELOCITY_TYPE_MASK,
        0, 0, 0, v[0], v[1], v[2], 0, 0, 0, yaw, 0,
    ).pack(codec)  # fmt: skip
    buf = pack_setpoint(seq, 7, 191, ms, 7, 1, mav.MAV_FRAME_LOCAL_NED, VELOCITY_TYPE_MASK, v, yaw)
    assert buf == ref
    rx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    (m,) = rx.parse_buffer(buf)
    assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert m.get_seq() == seq
    assert (m.vx, m.vy, m.vz, m.yaw) == (*v, yaw)


def test_setpoint_zero_payload_tail_trimmed_like_pymavlink() -> None:
    codec = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    ref = mav.MAVLink_set_position_target_local_ned_message(
        0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    ).pack(codec)
    assert pack_setpoint(0, 1, 191, 0, 0, 0, 0, 0, (0.0, 0.0, 0.0), 0.0) == ref
    assert len(ref) < 12 + 53  # trimmed


@given(
    seq=st.integers(0, 255),
    ms=st.integers(0, 2**32 - 1),
    p=vel,
    v=st.tuples(f32, f32, st.sampled_from([0.0, 1.5])),
)
def test_local_position_decodes_pymavlink_frames(
    seq: int, ms: int, p: tuple[float, float, float], v: tuple[float, float, float]
) -> None:
    fc = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    fc.seq = seq
    buf = mav.MAVLink_local_position_ned_message(ms, *p, *v).pack(fc)
    assert decode_local_position(buf, 3) == (ms, *p, *v)
    assert decode_local_position(buf, 4) is None  # another vehicle


def test_local_position_rejects_what_pymavlink_must_handle() -> None:
    fc = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    buf = mav.MAVLink_local_position_ned_message(5, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(fc)
    bad_crc = buf[:-1] + bytes(((buf[-1] + 1) & 0xFF,))
    assert decode_local_position(bad_crc, 3) is None
    assert decode_local_position(buf + buf, 3) is None  # two frames
    assert decode_local_position(buf[:-3], 3) is None  # truncated
    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(fc)
    assert decode_local_position(hb, 3) is None
    signed = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    signed.signing.secret_key = bytes(32)
    signed.signing.sign_outgoing = True
    sbuf = mav.MAVLink_local_position_ned_message(5, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(signed)
    assert decode_local_position(sbuf, 3) is None
    v1 = mav.MAVLink_local_position_ned_message(5, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3).pack(
        fc, force_mavlink1=True
    )
    assert decode_local_position(v1, 3) is None
    assert decode_local_position(b"", 3) is None


def test_nan_velocity_is_sent_as_pymavlink_would() -> None:
    codec = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    ref = mav.MAVLink_set_position_target_local_ned_message(
        1, 1, 1, 1, VELOCITY_TYPE_MASK, 0, 0, 0, math.nan, 0, 0, 0, 0, 0, 0, 0
    ).pack(codec)
    buf = pack_setpoint(0, 1, 191, 1, 1, 1, 1, VELOCITY_TYPE_MASK, (math.nan, 0.0, 0.0), 0.0)
    assert buf == ref
