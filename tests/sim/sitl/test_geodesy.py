"""Local ↔ geodetic conversion around an origin (known answers and round trips)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shared.errors import ConfigError
from shared.geodesy import GeoOrigin, geodetic_to_local, local_to_geodetic, parse_origin
from tests.sim.sitl.helpers import UNDER_LOAD


def test_known_answers() -> None:
    o = GeoOrigin(0.0, 0.0, 100.0)
    lat, lon, alt = local_to_geodetic(o, np.array([[110574.0, 0.0, 5.0], [0.0, 111319.5, 0.0]]))
    np.testing.assert_allclose(lat, [1.0, 0.0], atol=1e-4)  # 1° of latitude at the equator
    np.testing.assert_allclose(lon, [0.0, 1.0], atol=1e-4)
    np.testing.assert_allclose(alt, [105.0, 100.0])
    # At 60° N a degree of longitude is about half as long.
    o60 = GeoOrigin(60.0, 10.0, 0.0)
    _, lon60, _ = local_to_geodetic(o60, np.array([0.0, 55800.0, 0.0]))
    assert float(lon60) == pytest.approx(11.0, abs=0.01)


@UNDER_LOAD
@given(
    lat=st.floats(-80, 80),
    lon=st.floats(-179, 179),
    xyz=st.lists(st.floats(-5000, 5000), min_size=3, max_size=3),
)
def test_round_trip(lat: float, lon: float, xyz: list[float]) -> None:
    o = GeoOrigin(lat, lon, 300.0)
    p = np.array([xyz])
    back = geodetic_to_local(o, *local_to_geodetic(o, p))
    np.testing.assert_allclose(back, p, atol=1e-6)


def test_parse_origin() -> None:
    assert parse_origin("47.5, 8.5, 400") == GeoOrigin(47.5, 8.5, 400.0)
    assert parse_origin("1,2") == GeoOrigin(1.0, 2.0, 0.0)
    for bad in ("", "1", "a,b", "91,0", "0,181", "nan,0", "1,2,3,4"):
        with pytest.raises(ConfigError):
            parse_origin(bad)
