"""A show frame turned from north (origin.heading_deg) and its crossings into north-aligned
frames: the autopilot's NED, the SITL's local frame, the wind's true bearings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.frames import ShowAxes, cos_sin_deg, local_to_ned3
from sim.physics.wind import parse_wind


@pytest.mark.parametrize("heading", [0.0, 90.0, 180.0, -90.0, 33.0, 721.5])
def test_round_trips_and_agreement(heading: float) -> None:
    ax = ShowAxes(heading)
    rng = np.random.default_rng(1)
    for v in rng.normal(size=(20, 3)) * 10:
        x, y, z = (float(c) for c in v)
        ned = ax.to_ned((x, y, z))
        assert ax.from_ned(ned) == pytest.approx((x, y, z), abs=1e-12)
        north = ax.to_north(np.array([x, y, z]))
        assert ned == pytest.approx((north[0], north[1], -z), abs=1e-12)
        assert ax.from_north(north) == pytest.approx([x, y, z], abs=1e-12)
    # the show's x axis is `heading` clockwise from north: (1, 0) lands on that bearing
    n, e, _ = ax.to_ned((1.0, 0.0, 0.0))
    assert math.degrees(math.atan2(e, n)) % 360 == pytest.approx(heading % 360)


def test_no_heading_is_exactly_the_plain_edge() -> None:
    ax = ShowAxes()
    for v in [(1.5, -2.25, 3.0), (-0.0, 7.0, -1e-9)]:
        assert ax.to_ned(v) == local_to_ned3(v)
    assert cos_sin_deg(90.0) == (0.0, 1.0)
    assert cos_sin_deg(-270.0) == (0.0, 1.0)


@pytest.mark.parametrize("spec", ["steady=5@270", "steady=4@45,shear", "sine=1@0.5"])
def test_a_wind_spec_blows_the_same_way_over_the_ground_in_a_turned_frame(spec: str) -> None:
    """Bearings are true: a frame turned by 90° feels the same wind, expressed in its axes."""
    ax = ShowAxes(90.0)
    pos_north = np.array([[0.0, 0.0, 10.0], [5.0, -3.0, 20.0]])
    north = parse_wind(spec, 2, seed=3, heading_deg=0.0).velocity(1.25, pos_north)
    turned = parse_wind(spec, 2, seed=3, heading_deg=90.0).velocity(1.25, ax.from_north(pos_north))
    assert np.allclose(ax.to_north(turned), north, atol=1e-12)
