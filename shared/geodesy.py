"""Local tangent plane ↔ geodetic (WGS-84) conversions around a show origin.

Local frame: x = north, y = east, z = up (metres) from the origin; geodetic:
latitude / longitude in degrees, altitude in metres above mean sea level (the
origin's altitude is taken as given, no geoid model). The mapping uses the
WGS-84 meridian and prime-vertical radii of curvature at the origin's latitude,
which is accurate to millimetres over a few kilometres — a show site — and is
exactly invertible. Pure and vectorised: arrays (N,) / (N, 3), no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.errors import ConfigError
from shared.frames import F64

__all__ = ["GeoOrigin", "geodetic_to_local", "local_to_geodetic", "parse_origin"]

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True)
class GeoOrigin:
    """Where the local frame's (0, 0, 0) sits: latitude, longitude [deg], altitude AMSL [m]."""

    lat: float
    lon: float
    alt: float

    def radii(self) -> tuple[float, float]:
        """Metres per radian of latitude (north) and of longitude (east) at the origin."""
        s = math.sin(math.radians(self.lat))
        w = math.sqrt(1.0 - WGS84_E2 * s * s)
        r_meridian = WGS84_A * (1.0 - WGS84_E2) / (w * w * w)
        r_normal = WGS84_A / w
        return r_meridian, r_normal * math.cos(math.radians(self.lat))


def local_to_geodetic(origin: GeoOrigin, pos: F64) -> tuple[F64, F64, F64]:
    """Local positions (…, 3) [m] → (lat [deg], lon [deg], alt AMSL [m]) arrays (…)."""
    p = np.asarray(pos, dtype=np.float64)
    rn, re = origin.radii()
    lat = origin.lat + np.degrees(p[..., 0] / rn)
    lon = origin.lon + np.degrees(p[..., 1] / re)
    alt = origin.alt + p[..., 2]
    return lat, lon, np.asarray(alt, dtype=np.float64)


def geodetic_to_local(
    origin: GeoOrigin, lat: F64 | float, lon: F64 | float, alt: F64 | float
) -> F64:
    """Inverse of :func:`local_to_geodetic`: (lat, lon [deg], alt AMSL [m]) → local (…, 3) [m]."""
    rn, re = origin.radii()
    la = np.asarray(lat, dtype=np.float64)
    lo = np.asarray(lon, dtype=np.float64)
    dlon = (lo - origin.lon + 180.0) % 360.0 - 180.0
    x = np.radians(la - origin.lat) * rn
    y = np.radians(dlon) * re
    z = np.asarray(alt, dtype=np.float64) - origin.alt
    out: F64 = np.stack(np.broadcast_arrays(x, y, z), axis=-1)
    return out


def parse_origin(spec: str) -> GeoOrigin:
    """``"LAT,LON,ALT"`` (deg, deg, m AMSL) → :class:`GeoOrigin`; ConfigError when malformed."""
    parts = [p.strip() for p in spec.split(",")]
    if len(parts) not in (2, 3):
        raise ConfigError(
            f"bad origin {spec!r}", where="--origin", why="expected LAT,LON[,ALT] in degrees/metres"
        )
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(
            f"bad origin {spec!r}", where="--origin", why="LAT, LON and ALT must be numbers"
        ) from None
    lat, lon = vals[0], vals[1]
    alt = vals[2] if len(vals) == 3 else 0.0
    if not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"bad origin {spec!r}", where="--origin", why="values must be finite")
    if not -90.0 < lat < 90.0:
        raise ConfigError(
            f"bad origin {spec!r}", where="--origin", why="latitude must be in (-90, 90)"
        )
    if not -180.0 <= lon <= 180.0:
        raise ConfigError(
            f"bad origin {spec!r}", where="--origin", why="longitude must be in [-180, 180]"
        )
    return GeoOrigin(lat, lon, alt)
