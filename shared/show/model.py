"""The ``skyform-show/1`` show-file model (pydantic v2).

Local frame: x = north, y = east, z = up, metres; times in seconds from show
start (t = 0 is the moment the drones leave their homes). Body-frame offsets
are ``[forward, right, up]`` in the virtual structure's frame, which the
leader's heading χ0 (from north, clockwise) and pitch γ0 (climbing positive)
rotate into the local frame. Drone slots are numbered 1..N; array entries are
in slot order; in the communication graph the leader is node 0 and slot k is node k.

Types are strict: a number must be a JSON number (an integer is fine where a float
is asked for; a string such as ``"1"`` or a boolean is refused), an integer an
integer. Every coordinate and offset (leader positions, formation offsets, fence
vertices, the origin's altitude) lies within ±:data:`MAX_COORDINATE_M` (100 km), far
more than any show spans: the admission rules square and difference these numbers, and
huge ones (1e200) overflowed to inf.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator, model_validator

__all__ = [
    "FORMAT",
    "MAX_COORDINATE_M",
    "ControllerOverrides",
    "Formations",
    "Geofence",
    "Leader",
    "LeaderKeyframe",
    "Lights",
    "Limits",
    "Origin",
    "Show",
    "Topology",
]

FORMAT = "skyform-show/1"

MAX_COORDINATE_M = 100_000.0
"""Largest |coordinate| (m): positions, offsets and fence vertices in the local frame, and
the origin's altitude AMSL."""

Coord = Annotated[float, Field(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
"""One coordinate (m) of the local or body frame."""

# Strict(False) on the tuples only: a decoded JSON array is a list, which strict mode
# refuses as a tuple; their elements stay strict (the models' config).
Vec3 = Annotated[tuple[Coord, Coord, Coord], Strict(False)]
Vec2 = Annotated[tuple[Coord, Coord], Strict(False)]
RGB = Annotated[
    tuple[
        Annotated[int, Field(ge=0, le=255)],
        Annotated[int, Field(ge=0, le=255)],
        Annotated[int, Field(ge=0, le=255)],
    ],
    Strict(False),
]
Time = Annotated[float, Field(ge=0.0)]


class _Strict(BaseModel):
    # strict: pydantic's lax mode took "1" and true as numbers, 10.0 as an integer
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)


def _check_increasing(times: list[float], where: str) -> None:
    for k in range(1, len(times)):
        if times[k] <= times[k - 1]:
            raise ValueError(
                f"{where}[{k}].t = {times[k]} is not after {where}[{k - 1}].t = {times[k - 1]}"
                " (keyframe times must increase)"
            )


class Origin(_Strict):
    """Geodetic anchor of the local frame, for real flights (WGS-84, metres AMSL)."""

    lat: Annotated[float, Field(ge=-90, le=90)]
    lon: Annotated[float, Field(ge=-180, le=180)]
    alt_amsl: Coord = 0.0
    heading_deg: float = Field(0.0, description="local x axis, degrees from true north, clockwise")


class LeaderKeyframe(_Strict):
    t: Time
    pos: Vec3
    heading_deg: float = 0.0
    pitch_deg: Annotated[float, Field(ge=-89.0, le=89.0)] = 0.0


class Leader(_Strict):
    """The virtual leader (x0, y0, z0, χ0, γ0)."""

    interp: Literal["spline", "smooth"] = "smooth"
    orientation: Literal["keyframes", "velocity"] = "keyframes"
    keyframes: Annotated[list[LeaderKeyframe], Field(min_length=1)]

    @model_validator(mode="after")
    def _times(self) -> Leader:
        _check_increasing([k.t for k in self.keyframes], "leader.keyframes")
        return self


class FormationKeyframe(_Strict):
    t: Time
    offsets: Annotated[list[Vec3], Field(min_length=1)]


class Formations(_Strict):
    """Body-frame offsets p_i^body(t); equal consecutive keyframes hold a shape."""

    interp: Literal["smooth", "linear"] = "smooth"
    keyframes: Annotated[list[FormationKeyframe], Field(min_length=1)]

    @model_validator(mode="after")
    def _times(self) -> Formations:
        _check_increasing([k.t for k in self.keyframes], "formations.keyframes")
        return self


class LightKeyframe(_Strict):
    t: Time
    colors: Annotated[list[RGB], Field(min_length=1)]


class Lights(_Strict):
    """LED colours, 0–255 per channel."""

    interp: Literal["step", "linear"] = "linear"
    keyframes: Annotated[list[LightKeyframe], Field(min_length=1)]

    @model_validator(mode="after")
    def _times(self) -> Lights:
        _check_increasing([k.t for k in self.keyframes], "lights.keyframes")
        return self


class Limits(_Strict):
    """Flight envelope the show and the controller must respect (m, m/s, m/s²)."""

    min_separation: Annotated[float, Field(gt=0)] = 1.5
    max_speed_xy: Annotated[float, Field(gt=0)] = 8.0
    max_speed_up: Annotated[float, Field(gt=0)] = 4.0
    max_speed_down: Annotated[float, Field(gt=0)] = 3.0
    max_accel: Annotated[float, Field(gt=0)] = 4.0
    max_altitude: Annotated[float, Field(gt=0)] = 120.0
    min_altitude: Annotated[float, Field(ge=0)] = 0.0

    @model_validator(mode="after")
    def _band(self) -> Limits:
        if self.min_altitude >= self.max_altitude:
            raise ValueError(
                f"limits.min_altitude = {self.min_altitude} must be below "
                f"limits.max_altitude = {self.max_altitude}"
            )
        return self


class Geofence(_Strict):
    """Horizontal fence: a simple polygon of (x, y) vertices in the local frame (m)."""

    polygon: Annotated[list[Vec2], Field(min_length=3)]


Pinned = (
    Literal["all", "nearest"] | Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=1)]
)


class KnnTopology(_Strict):
    kind: Literal["knn"] = "knn"
    k: Annotated[int, Field(ge=1)] = 4
    pinned: Pinned = "all"


class TreeTopology(_Strict):
    """Minimum spanning tree over the homes."""

    kind: Literal["tree"]
    pinned: Pinned = "nearest"


class CompleteTopology(_Strict):
    kind: Literal["complete"]
    pinned: Pinned = "all"


class EdgesTopology(_Strict):
    """Explicit undirected edges ``[a, b, weight]`` between graph nodes (0 = leader)."""

    kind: Literal["edges"]
    edges: Annotated[
        list[Annotated[tuple[int, int, Annotated[float, Field(gt=0)]], Strict(False)]],
        Field(min_length=1),
    ]
    pinned: Pinned | None = None


Topology = Annotated[
    KnnTopology | TreeTopology | CompleteTopology | EdgesTopology, Field(discriminator="kind")
]


class ControllerOverrides(_Strict):
    """Optional gain overrides for the control core (see shared.control.gains)."""

    k1: Annotated[float, Field(gt=0)] | None = None
    k2: Annotated[float, Field(gt=0)] | None = None
    tau_f: Annotated[float, Field(gt=0)] | None = None
    L_pos: Annotated[float, Field(gt=0)] | None = None
    L_vel: Annotated[float, Field(gt=0)] | None = None
    observer: Literal["sgn", "sat", "tanh"] | None = None
    boundary: Annotated[float, Field(gt=0)] | None = None


class Show(_Strict):
    """A whole show (format ``skyform-show/1``)."""

    format: Literal["skyform-show/1"] = Field(description="always 'skyform-show/1'")
    name: Annotated[str, Field(min_length=1, max_length=200)]
    drones: Annotated[int, Field(ge=1, le=100_000)]
    duration: Annotated[float, Field(gt=0, le=24 * 3600)]
    origin: Origin | None = None
    leader: Leader
    formations: Formations
    lights: Lights | None = None
    limits: Limits = Limits()
    geofence: Geofence | None = None
    topology: Topology = KnnTopology()
    controller: ControllerOverrides | None = None

    @field_validator("name")
    @classmethod
    def _printable(cls, v: str) -> str:
        if not v.isprintable():
            raise ValueError("name must be printable text (no control characters)")
        return v

    @model_validator(mode="after")
    def _counts(self) -> Show:
        n = self.drones
        for i, kf in enumerate(self.formations.keyframes):
            if len(kf.offsets) != n:
                raise ValueError(
                    f"formations.keyframes[{i}].offsets has {len(kf.offsets)} entries "
                    f"but drones = {n}"
                )
        if self.lights is not None:
            for i, lk in enumerate(self.lights.keyframes):
                if len(lk.colors) != n:
                    raise ValueError(
                        f"lights.keyframes[{i}].colors has {len(lk.colors)} entries "
                        f"but drones = {n}"
                    )
        times: list[tuple[str, list[float]]] = [
            ("leader", [k.t for k in self.leader.keyframes]),
            ("formations", [k.t for k in self.formations.keyframes]),
            ("lights", [k.t for k in self.lights.keyframes] if self.lights else []),
        ]
        for name, ts in times:
            for i, t in enumerate(ts):
                if t > self.duration:
                    raise ValueError(
                        f"{name}.keyframes[{i}].t = {t} is after the show's duration "
                        f"{self.duration}"
                    )
        pinned = self.topology.pinned
        if isinstance(pinned, list):
            bad = [p for p in pinned if p > n]
            if bad:
                raise ValueError(f"topology.pinned names slots {bad} beyond drones = {n}")
        if isinstance(self.topology, EdgesTopology):
            for i, (a, b, _) in enumerate(self.topology.edges):
                if not (0 <= a <= n and 0 <= b <= n) or a == b:
                    raise ValueError(
                        f"topology.edges[{i}] = [{a}, {b}] must join two different nodes "
                        f"in 0..{n} (0 is the leader)"
                    )
        return self
