"""Known answers for the autopilot's outer loops (pure functions)."""

from __future__ import annotations

import math

import pytest

from sim.sitl import guidance as gd
from sim.sitl.setpoints import Setpoint

LIM = gd.Limits(up=3.0, down=1.5)


def test_limit_scales_horizontal_and_clamps_vertical() -> None:
    assert gd.limit((6.0, 8.0, 5.0), 5.0, LIM) == pytest.approx((3.0, 4.0, 3.0))
    assert gd.limit((1.0, 0.0, -9.0), 5.0, LIM) == (1.0, 0.0, -1.5)
    assert gd.limit((6.0, 8.0, 0.0), 5.0, gd.Limits(3.0, 1.5, xy_cap=1.0)) == pytest.approx(
        (0.6, 0.8, 0.0)
    )


def test_track_combines_velocity_position_and_acceleration() -> None:
    sp = Setpoint(pos=(1.0, 0.0, 10.0), vel=(2.0, 0.0, 0.0), acc=(1.0, 0.0, 0.0))
    v = gd.track((0.0, 0.0, 10.0), sp, 12.0, 12.0, LIM)
    assert v == pytest.approx((2.0 + gd.KP_POS * 1.0 + 0.35, 0.0, 0.0))


def test_tilt_known_answers() -> None:
    roll, pitch = gd.tilt(0.0, (gd.G, 0.0, 0.0))  # 1 g forward: 45° nose down
    assert pitch == pytest.approx(-math.pi / 4)
    assert roll == pytest.approx(0.0)
    roll, pitch = gd.tilt(math.pi / 2, (gd.G, 0.0, 0.0))  # facing east, accelerating north
    assert roll == pytest.approx(-math.pi / 4)
    assert pitch == pytest.approx(0.0, abs=1e-12)


def test_yaw_rate_takes_the_short_way_and_saturates() -> None:
    assert gd.yaw_rate(math.radians(170), math.radians(-170), None) > 0
    assert gd.yaw_rate(0.0, math.pi / 2, None) == pytest.approx(gd.YAW_RATE_MAX)
    assert gd.yaw_rate(0.0, None, 0.2) == 0.2
    assert gd.yaw_rate(0.0, None, None) == 0.0
