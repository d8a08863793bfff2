"""interpret(): the frames and type_mask rules of each flavour, without sockets.

PX4's rules are those of MavlinkReceiver::handle_message_set_position_target_local_ned /
_global_int (src/modules/mavlink/mavlink_receiver.cpp, PX4 1.14+); the UDP side of them
is in test_autopilot_rules.py."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.geodesy import GeoOrigin, local_to_geodetic
from sim.sitl import Flavour
from sim.sitl.inbound import SetpointIn
from sim.sitl.setpoints import Setpoint, interpret
from tests.sim.sitl.helpers import UNDER_LOAD

NAN = math.nan
PX4, APM = Flavour.PX4, Flavour.ARDUPILOT
ORIGIN = GeoOrigin(47.4, 8.5, 400.0)
HOME = (1.0, 2.0, 0.0)
POS = (5.0, 6.0, 3.0)  # the vehicle, 3 m up
YAW = math.pi / 2  # facing east
VEL_YAW = 0x9C7  # velocity + yaw: the Skyform agent, MAVSDK set_velocity_ned
POS_ONLY = 0xDF8
VEL_ONLY = 0xDC7
ACC_ONLY = 0xC3F
FORCE = 0x200


def sp(
    frame: int, mask: int, x: float = 0, y: float = 0, z: float = 0, vx: float = 0,
    vy: float = 0, vz: float = 0, ax: float = 0, ay: float = 0, az: float = 0,
    yaw: float = 0, yaw_rate: float = 0, is_global: bool = False,
) -> SetpointIn:  # fmt: skip
    return SetpointIn(
        255, 190, 1, 1, is_global, frame, mask, x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate
    )


def run(s: SetpointIn, flavour: Flavour = PX4) -> Setpoint | None:
    return interpret(
        s, yaw=YAW, pos=POS, home=HOME, home_amsl=ORIGIN.alt, origin=ORIGIN, flavour=flavour
    )


def approx(v: tuple[float, ...] | None) -> object:
    return pytest.approx(v, abs=1e-6, nan_ok=True)


# ---- PX4: which frames -------------------------------------------------------------------


@pytest.mark.parametrize("frame", [0, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 20, 21, 255])
def test_px4_drops_every_local_frame_but_local_ned_and_body_ned(frame: int) -> None:
    # "SET_POSITION_TARGET_LOCAL_NED coordinate frame %u unsupported": return.
    assert run(sp(frame, VEL_YAW, vx=1.0)) is None
    assert run(sp(frame, POS_ONLY, x=1.0)) is None
    assert run(sp(1, VEL_YAW, vx=1.0)) is not None
    assert run(sp(8, VEL_YAW, vx=1.0)) is not None


def test_ardupilot_still_takes_the_offset_frames_around_the_vehicle() -> None:
    # Unchanged: ArduCopter's LOCAL_OFFSET_NED / BODY_OFFSET_NED are around the vehicle.
    assert run(sp(7, POS_ONLY, x=1.0), APM) == Setpoint(pos=(6.0, 6.0, 3.0))
    r = run(sp(9, POS_ONLY, x=1.0), APM)
    assert r is not None
    assert r.pos == approx((5.0, 7.0, 3.0))
    assert run(sp(8, POS_ONLY, x=1.0), APM) is not None
    assert run(sp(1, VEL_YAW, vx=NAN), APM) is None  # NaN in a used field rejects
    assert run(sp(2, VEL_YAW), APM) is None


# ---- PX4 LOCAL_NED -----------------------------------------------------------------------


def test_px4_local_ned_masks_per_axis_and_a_nan_is_no_rejection() -> None:
    r = run(sp(1, 0x4 | 0x1C0 | 0xC00, x=3.0, y=-1.0, z=-9.0, vz=-1.0))
    assert r is not None
    assert r.pos == approx((HOME[0] + 3.0, HOME[1] - 1.0, NAN))  # around home, z ignored
    assert r.vel == approx((0.0, 0.0, 1.0))  # NED down −1 → up 1
    assert r.acc is None
    # NaN in a used field: that axis is NaN (no target there), the setpoint stands.
    r = run(sp(1, VEL_YAW, vx=NAN, vy=2.0, vz=0.0, yaw=0.5))
    assert r == Setpoint(vel=approx((NAN, 2.0, 0.0)), yaw=0.5)  # type: ignore[arg-type]
    r = run(sp(1, POS_ONLY, x=NAN, y=1.0, z=-4.0))
    assert r is not None
    assert r.pos == approx((NAN, 3.0, 4.0))


def test_px4_agent_velocity_and_yaw() -> None:
    # The Skyform agent's LOCAL_NED velocity + yaw (0x9C7), and yaw taken raw.
    r = run(sp(1, VEL_YAW, vx=1.0, vy=-2.0, vz=0.5, yaw=-1.2))
    assert r == Setpoint(vel=approx((1.0, -2.0, -0.5)), yaw=-1.2)  # type: ignore[arg-type]


def test_px4_drops_a_setpoint_without_position_velocity_or_acceleration() -> None:
    # "SET_POSITION_TARGET_LOCAL_NED invalid": all NaN, whatever yaw comes with it.
    assert run(sp(1, 0x1FF | 0x800, yaw=1.0)) is None  # a yaw alone
    assert run(sp(1, 0xFFF)) is None
    assert run(sp(1, VEL_YAW, vx=NAN, vy=NAN, vz=NAN)) is None  # used, but all NaN
    assert run(sp(1, 0, *([NAN] * 9), yaw=1.0, yaw_rate=1.0)) is None
    assert run(sp(1, 0x1FF | 0x800, yaw=1.0), APM) == Setpoint(yaw=1.0)  # ArduCopter: a yaw


def test_px4_drops_force_with_an_acceleration() -> None:
    assert run(sp(1, ACC_ONLY | FORCE, ax=1.0)) is None  # "force not supported"
    assert run(sp(1, VEL_YAW | FORCE, vx=1.0)) == Setpoint(vel=(1.0, 0.0, -0.0), yaw=0.0)
    r = run(sp(1, ACC_ONLY, ax=1.0, az=-2.0))
    assert r is not None
    assert r.acc == approx((1.0, 0.0, 2.0))


def test_px4_infinity_is_not_commanded_either() -> None:
    r = run(sp(1, VEL_YAW, vx=math.inf, vy=1.0))
    assert r is not None
    assert r.vel == approx((NAN, 1.0, 0.0))


# ---- PX4 BODY_NED ------------------------------------------------------------------------


def test_px4_body_ned_rotates_velocity_by_the_yaw_and_has_no_position() -> None:
    # Position used by the mask (0x9C0: position + velocity + yaw): PX4 sets it NaN anyway.
    r = run(sp(8, 0x9C0, x=2.0, y=0.0, z=-1.0, vx=1.0, vy=0.5, vz=-0.2, yaw=YAW))
    assert r is not None
    assert r.pos is None
    assert r.vel == approx((-0.5, 1.0, 0.2))  # forward → east, right → south
    assert r.yaw == YAW  # raw, not rotated (ArduCopter adds the vehicle's yaw)
    a = run(sp(8, 0x9C0, vx=1.0, yaw=0.3), APM)
    assert a is not None
    assert a.yaw == pytest.approx(0.3 + YAW)


def test_px4_body_ned_fields_are_all_or_nothing() -> None:
    # One velocity ignore bit set: no velocity at all; a position alone is no setpoint.
    assert run(sp(8, VEL_YAW | 0x20, vx=1.0)) is None
    assert run(sp(8, POS_ONLY, x=1.0)) is None
    r = run(sp(8, 0xC07 | 0x20, vx=1.0, ax=0.0, ay=2.0, az=1.0))  # velocity out, accel in
    assert r is not None
    assert r.vel is None
    assert r.acc == approx((-2.0, 0.0, -1.0))  # right → south; down 1 → up −1


# ---- PX4 GLOBAL_INT ----------------------------------------------------------------------


def geo(n: float, e: float) -> tuple[float, float]:
    lat, lon, _ = local_to_geodetic(ORIGIN, [n, e, 0.0])  # type: ignore[arg-type]
    return float(lat) * 1e7, float(lon) * 1e7


@pytest.mark.parametrize(("frame", "z"), [(5, 410.0), (6, 10.0), (11, 10.0)])
def test_px4_global_position_frames(frame: int, z: float) -> None:
    lat, lon = geo(30.0, -20.0)
    r = run(sp(frame, POS_ONLY, x=lat, y=lon, z=z, is_global=True))
    assert r is not None
    assert r.pos == pytest.approx((30.0, -20.0, 10.0), abs=0.01)


@pytest.mark.parametrize("frame", [0, 1, 3, 10, 7])
def test_px4_global_position_in_another_frame_is_dropped(frame: int) -> None:
    lat, lon = geo(30.0, -20.0)
    assert run(sp(frame, POS_ONLY, x=lat, y=lon, z=10.0, is_global=True)) is None
    # ... but the frame is read only for a position: velocity alone is NED in any frame.
    r = run(sp(frame, VEL_ONLY, vx=1.0, vz=-1.0, is_global=True))
    assert r is not None
    assert r.vel == approx((1.0, 0.0, 1.0))
    # ArduCopter (unchanged) also takes the non-INT GLOBAL frames' positions.
    apm = run(sp(frame, POS_ONLY, x=lat, y=lon, z=10.0, is_global=True), APM)
    assert (apm is not None) is (frame in (0, 3, 10))


def test_px4_global_position_is_all_or_nothing_and_velocity_per_axis() -> None:
    lat, lon = geo(30.0, -20.0)
    # Z_IGNORE: no position at all; velocity masked per axis (vy ignored).
    r = run(sp(6, 0x4 | 0x10 | 0x1C0 | 0xC00, x=lat, y=lon, vx=1.0, vz=-2.0, is_global=True))
    assert r is not None
    assert r.pos is None
    assert r.vel == approx((1.0, NAN, 2.0))
    assert run(sp(6, 0x4 | 0x38 | 0x1C0 | 0xC00, x=lat, y=lon, is_global=True)) is None
    # A NaN altitude (a float on the wire) is no height target, the rest stands.
    r = run(sp(6, POS_ONLY, x=lat, y=lon, z=NAN, is_global=True))
    assert r is not None
    assert r.pos == pytest.approx((30.0, -20.0, NAN), abs=0.01, nan_ok=True)


# ---- never raises, nothing infinite ------------------------------------------------------


@settings(UNDER_LOAD, max_examples=400)
@given(
    is_global=st.booleans(),
    frame=st.integers(0, 21),
    mask=st.integers(0, 0xFFF),
    vals=st.lists(
        st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=11, max_size=11
    ),
)
def test_px4_result_is_finite_or_nan(
    is_global: bool, frame: int, mask: int, vals: list[float]
) -> None:
    r = run(SetpointIn(255, 190, 1, 1, is_global, frame, mask, *vals))
    if r is None:
        return
    fields = [f for f in (r.pos, r.vel, r.acc) if f is not None]
    assert fields  # PX4 needs a position, velocity or acceleration
    for f in fields:
        assert not all(math.isnan(c) for c in f)
        assert not any(math.isinf(c) for c in f)
    assert r.yaw is None or math.isfinite(r.yaw)
