"""The SITL's hand-framed messages are pymavlink's bytes, and its fast inbound decode
agrees with pymavlink's parse."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from shared.geodesy import GeoOrigin
from shared.mavlink_dialect import mav
from sim.sitl import telemetry as tm
from sim.sitl.fastframe import FastMessage, decode_exact
from sim.sitl.inbound import SetpointIn, decode, decode_setpoint_frame
from sim.sitl.vehicle import Kinematics, Vehicle
from tests.sim.sitl.helpers import UNDER_LOAD

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def _pymavlink_twin(msg: FastMessage) -> bytes:
    codec = mav.MAVLink(None, srcSystem=9, srcComponent=1)
    codec.seq = 77
    return bytes(msg.cls(*msg.args).pack(codec))


def test_every_fast_builder_packs_pymavlinks_bytes() -> None:
    v = Vehicle(9, (1.0, 2.0, 0.0), GeoOrigin(47.0, 8.0, 400.0))
    v.observe(
        Kinematics((3.0, 4.0, 5.0), (0.5, -0.25, 1.0), (0.1, 0.0, 0.0), False, 47.0, 8.0, 405)
    )
    snap = v.snapshot()
    fast = 0
    for mid, build in tm.BUILDERS.items():
        msg = build(snap)
        if not isinstance(msg, FastMessage):
            continue
        fast += 1
        codec = mav.MAVLink(None, srcSystem=9, srcComponent=1)
        codec.seq = 77
        buf = msg.pack(codec)
        assert buf == _pymavlink_twin(msg), msg.get_type()
        (m,) = mav.MAVLink(None, srcSystem=1, srcComponent=1).parse_buffer(buf)
        assert m.get_msgId() == mid == msg.get_msgId()
        assert m.get_type() == msg.get_type()
    assert fast >= 6


def test_signed_link_falls_back_to_pymavlink() -> None:
    codec = mav.MAVLink(None, srcSystem=2, srcComponent=1)
    codec.signing.secret_key = bytes(32)
    codec.signing.sign_outgoing = True
    buf = tm.local_position(5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)).pack(codec)
    assert buf[2] & 1  # signed
    rx = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    rx.signing.secret_key = bytes(32)
    (m,) = rx.parse_buffer(buf)
    assert m.get_type() == "LOCAL_POSITION_NED"


@UNDER_LOAD
@given(
    seq=st.integers(0, 255),
    ms=st.integers(0, 2**32 - 1),
    p=st.tuples(f32, f32, f32),
    v=st.tuples(f32, f32, st.sampled_from([0.0, -1.0])),
)
def test_local_position_bytes(
    seq: int, ms: int, p: tuple[float, float, float], v: tuple[float, float, float]
) -> None:
    codec = mav.MAVLink(None, srcSystem=4, srcComponent=1)
    codec.seq = seq
    ref = mav.MAVLink_local_position_ned_message(ms, *p, *v).pack(codec)
    assert tm.local_position(ms, p, v).pack(codec) == ref


@UNDER_LOAD
@given(
    frame=st.sampled_from([1, 7, 8, 9]),
    mask=st.integers(0, 0xFFFF),
    vals=st.tuples(*([f32] * 11)),
    tgt=st.integers(0, 255),
)
def test_setpoint_fast_decode_matches_pymavlink(
    frame: int, mask: int, vals: tuple[float, ...], tgt: int
) -> None:
    codec = mav.MAVLink(None, srcSystem=3, srcComponent=191)
    buf = mav.MAVLink_set_position_target_local_ned_message(123, tgt, 1, frame, mask, *vals).pack(
        codec
    )
    (m,) = mav.MAVLink(None, srcSystem=1, srcComponent=1).parse_buffer(buf)
    slow = decode(m)
    fast = decode_setpoint_frame(buf)
    assert isinstance(fast, SetpointIn)
    assert fast == slow


def test_setpoint_fast_decode_rejects_the_rest() -> None:
    codec = mav.MAVLink(None, srcSystem=3, srcComponent=191)
    buf = mav.MAVLink_set_position_target_local_ned_message(
        1, 1, 1, 1, 0xDC7, 0, 0, 0, 1.0, 2.0, 3.0, 0, 0, 0, 0, 0
    ).pack(codec)
    assert decode_setpoint_frame(buf) is not None
    assert decode_setpoint_frame(buf[:-1] + bytes(((buf[-1] ^ 1),))) is None  # CRC
    assert decode_setpoint_frame(buf + buf) is None
    assert decode_setpoint_frame(buf[:5]) is None
    hb = mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(codec)
    assert decode_setpoint_frame(hb) is None
    assert decode_exact(hb, mav.MAVLink_heartbeat_message) is not None
