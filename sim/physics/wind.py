"""Wind and disturbance fields for the plants: air velocity (m/s) at each drone.

A wind spec is a preset name or ``key=value`` items joined by commas:

* ``steady=SPEED@FROM_DEG``: steady wind, m/s, meteorological direction
  (the direction it blows *from*, degrees clockwise from north);
* ``sine=AMP@HZ``: a sinusoidal gust along the steady wind's direction (east
  if there is none), amplitude m/s, frequency Hz, each drone with its own
  seeded phase;
* ``rand=SIGMA``: seeded Gauss–Markov gusts per drone, σ m/s, 2 s correlation;
* ``shear`` or ``shear=Z0``: the steady wind follows the log law over altitude,
  ``U(z) = U · ln(z/z0) / ln(10 m/z0)`` (its speed is the one at 10 m; z0 m,
  default 0.03, open terrain; zero at and below z0);
* ``turb=light|moderate|severe|W20``: Dryden turbulence, MIL-F-8785C low
  altitude (:mod:`sim.physics.turbulence`), W20 = 15 / 30 / 45 kt or a number in m/s;
* ``gust=AMP`` or ``gust=AMP@LEN_S``: a seeded train of 1-cosine gusts
  (:mod:`sim.physics.gusts`), amplitude m/s, length s (default 4).

Presets: ``none``/``calm`` (alone: an empty spec or item, or calm among other items,
is refused); ``light`` = ``steady=3@270,shear,turb=light,gust=1.5``;
``moderate`` = ``steady=6@270,shear,turb=moderate,gust=3``; ``severe`` =
``steady=10@270,shear,turb=severe,gust=5``. Items after a preset override the
preset's item of the same key (``moderate,steady=8@90``).

Components add. New keys register in :data:`COMPONENTS`, presets in :data:`PRESETS`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from shared.errors import ConfigError
from shared.frames import F64, cos_sin_deg
from sim.physics.gusts import GustTrain
from sim.physics.turbulence import LEVELS_W20, DrydenField

__all__ = [
    "COMPONENTS",
    "PRESETS",
    "DrydenField",
    "GustTrain",
    "RandomGusts",
    "SineGust",
    "SteadyWind",
    "WindComponent",
    "WindField",
    "check_seed",
    "parse_wind",
]


def _add_outer(out: F64, s: F64, v: F64) -> None:
    """out += s ⊗ v for s (N,) and v (3,), column by column (contiguous for a
    column-major ``out``; a broadcast (N, 1)·(3,) product is several times slower)."""
    for j in range(3):
        if v[j] != 0.0:
            out[:, j] += s * v[j]


class WindComponent(Protocol):
    def velocity(self, t: float, pos: F64) -> F64: ...


def _from_direction(from_deg: float) -> F64:
    """Unit vector the wind blows *towards*, local frame, for a 'from' direction."""
    c, s = cos_sin_deg(from_deg)
    return np.array([-c, -s, 0.0])


@dataclass
class SteadyWind:
    """Steady wind ``speed`` m/s from ``from_deg``; with ``z0`` (m) a log-law profile
    whose speed at 10 m is ``speed``."""

    speed: float
    from_deg: float
    z0: float | None = None

    def velocity(self, t: float, pos: F64) -> F64:
        out = np.zeros(pos.shape)
        self.add_to(out, t, pos)
        return out

    def add_to(self, out: F64, t: float, pos: F64) -> None:
        """Add the steady wind at the positions (N, 3) to ``out`` (N, 3) m/s."""
        v = self.speed * _from_direction(self.from_deg)
        if self.z0 is None:
            out += v
            return
        z0 = self.z0
        prof = np.maximum(pos[:, 2], z0)
        prof *= 1.0 / z0
        np.log(prof, out=prof)
        _add_outer(out, prof, v * (1.0 / math.log(10.0 / z0)))


@dataclass
class SineGust:
    amp: float
    hz: float
    direction: F64
    phase: F64

    def velocity(self, t: float, pos: F64) -> F64:
        s = self.amp * np.sin(2 * math.pi * self.hz * t + self.phase)
        return s[:, None] * self.direction[None, :]

    def add_to(self, out: F64, t: float, pos: F64) -> None:
        s = np.sin(2 * math.pi * self.hz * t + self.phase)
        _add_outer(out, s, self.amp * self.direction)


@dataclass
class RandomGusts:
    """First-order Gauss–Markov gusts per drone (σ m/s, correlation time s), seeded."""

    sigma: float
    rng: np.random.Generator
    tau: float = 2.0
    _state: F64 | None = None
    _t: float = 0.0

    def velocity(self, t: float, pos: F64) -> F64:
        n = pos.shape[0]
        if self._state is None or self._state.shape[0] != n:
            self._state = self.rng.normal(0.0, self.sigma, (n, 3)) * np.array([1, 1, 0.3])
            self._t = t
        dt = max(t - self._t, 0.0)
        if dt > 0:
            phi = math.exp(-dt / self.tau)
            noise = self.rng.normal(0.0, self.sigma * math.sqrt(1 - phi * phi), (n, 3))
            self._state = phi * self._state + noise * np.array([1, 1, 0.3])
            self._t = t
        return self._state.copy()


@dataclass
class WindField:
    """The sum of the spec's components; ``velocity(t, pos)`` with t non-decreasing."""

    spec: str
    components: list[WindComponent] = field(default_factory=list)

    def velocity(self, t: float, pos: F64, out: F64 | None = None) -> F64:
        """Air velocity (N, 3) m/s at the positions (N, 3); written into ``out`` if given."""
        if out is None:
            out = np.zeros_like(pos, dtype=np.float64)
        else:
            out.fill(0.0)
        for c in self.components:
            add = getattr(c, "add_to", None)
            if add is not None:  # components that accumulate in place (no temporaries)
                add(out, t, pos)
            else:
                out += c.velocity(t, pos)
        return out


@dataclass
class _Ctx:
    n: int
    rng: np.random.Generator
    steady: SteadyWind | None = None
    bounds: tuple[tuple[float, float], tuple[float, float]] | None = None
    top: float | None = None
    heading_deg: float = 0.0  # the frame's x axis from true north: spec bearings are true

    @property
    def downwind(self) -> F64:
        """Along the steady wind, else towards true north."""
        return _from_direction(self.steady.from_deg if self.steady else 180.0 - self.heading_deg)

    @property
    def mean_speed(self) -> float:
        return self.steady.speed if self.steady else 0.0


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _pair(key: str, value: str) -> tuple[float, float]:
    m = re.fullmatch(rf"({_NUM})@({_NUM})", value.strip())
    if not m:
        raise ConfigError(
            f"wind item {key}={value!r} is malformed", where="--wind", why=f"expected {key}=A@B"
        )
    return float(m.group(1)), float(m.group(2))


def _num(key: str, value: str) -> float:
    if not re.fullmatch(_NUM, value.strip()):
        raise ConfigError(
            f"wind item {key}={value!r} is malformed", where="--wind", why="expected a number"
        )
    return float(value)


def _steady(value: str, ctx: _Ctx) -> WindComponent:
    speed, frm = _pair("steady", value)
    if speed < 0 or speed > 40:
        raise ConfigError("steady wind speed out of range", where="--wind", why="0..40 m/s")
    if not 0 <= frm <= 360:  # 2700 for 270 is a typo, not a bearing to wrap
        raise ConfigError(
            "steady wind direction out of range",
            where="--wind",
            why=f"got {frm:g}°, expected the bearing it blows from, 0..360°: 270 is from the west",
        )
    # The spec's bearing is true (from north); the field runs in the frame's own axes.
    ctx.steady = SteadyWind(speed, frm - ctx.heading_deg)
    return ctx.steady


def _sine(value: str, ctx: _Ctx) -> WindComponent:
    amp, hz = _pair("sine", value)
    if amp < 0 or hz <= 0 or hz > 20:
        raise ConfigError("sine gust out of range", where="--wind", why="AMP ≥ 0, 0 < HZ ≤ 20")
    # along the steady wind, else blowing towards true east
    direction = _from_direction(ctx.steady.from_deg if ctx.steady else 270.0 - ctx.heading_deg)
    return SineGust(amp, hz, direction, ctx.rng.uniform(0, 0.5, ctx.n))


def _rand(value: str, ctx: _Ctx) -> WindComponent:
    sigma = _num("rand", value)
    if sigma < 0 or sigma > 20:
        raise ConfigError("random gust σ out of range", where="--wind", why="0..20 m/s")
    return RandomGusts(sigma, ctx.rng)


class _Zero:
    def velocity(self, t: float, pos: F64) -> F64:
        return np.zeros_like(pos, dtype=np.float64)


def _shear(value: str, ctx: _Ctx) -> WindComponent:
    z0 = 0.03 if value.strip() == "" else _num("shear", value)
    if not 1e-4 <= z0 <= 2.0:
        raise ConfigError("shear roughness length out of range", where="--wind", why="z0 in m")
    if ctx.steady is None:
        raise ConfigError("shear needs a steady wind", where="--wind", why="add steady=SPEED@FROM")
    ctx.steady.z0 = z0
    return _Zero()


def _turb(value: str, ctx: _Ctx) -> WindComponent:
    v = value.strip()
    if v not in LEVELS_W20 and not re.fullmatch(_NUM, v):
        raise ConfigError(
            f"wind item turb={value!r} is malformed",
            where="--wind",
            why=f"expected {'|'.join(LEVELS_W20)} or W20 in m/s",
        )
    w20 = LEVELS_W20[v] if v in LEVELS_W20 else float(v)
    if not 0 <= w20 <= 40:
        raise ConfigError(
            "turbulence W20 out of range", where="--wind", why="light|moderate|severe"
        )
    field = DrydenField(w20, ctx.mean_speed, ctx.downwind, ctx.rng, bounds=ctx.bounds)
    if ctx.top is not None:
        field.top = min(field.top, ctx.top)
    return field


def _gust(value: str, ctx: _Ctx) -> WindComponent:
    amp, length = _pair("gust", value) if "@" in value else (_num("gust", value), 4.0)
    if not 0 <= amp <= 20 or not 0.5 <= length <= 60:
        raise ConfigError("gust out of range", where="--wind", why="AMP 0..20 m/s, LEN 0.5..60 s")
    return GustTrain.seeded(amp, length, ctx.downwind, ctx.mean_speed, ctx.rng)


COMPONENTS: dict[str, Callable[[str, _Ctx], WindComponent]] = {
    "steady": _steady,
    "sine": _sine,
    "rand": _rand,
    "shear": _shear,
    "turb": _turb,
    "gust": _gust,
}
PRESETS: dict[str, str] = {
    "none": "",
    "calm": "",
    "light": "steady=3@270,shear,turb=light,gust=1.5",
    "moderate": "steady=6@270,shear,turb=moderate,gust=3",
    "severe": "steady=10@270,shear,turb=severe,gust=5",
}
_ORDER = {"steady": 0, "shear": 1}


def _expand(text: str) -> list[str]:
    """Items with presets expanded; a later item overrides an earlier one of the same key.

    An empty spec or item (``''``, ``,``, ``steady=5@270,``) and a calm preset among other
    items (``moderate,none``: calm would mean nothing there) are refused: each is a typo,
    and taking it as calm would rehearse in the wrong wind without a word."""
    items = [raw.strip() for raw in text.split(",")]
    if "" in items:
        raise ConfigError(
            f"empty wind item in {text!r}" if text.strip() else "empty wind spec",
            where="--wind",
            why="items are joined by single commas; 'none' for calm",
        )
    calm = [i for i in items if i in PRESETS and not PRESETS[i]]
    if calm and len(items) > 1:
        raise ConfigError(
            f"wind preset {calm[0]!r} combined with other items in {text!r}",
            where="--wind",
            why=f"{calm[0]!r} means no wind: give it alone",
        )
    out: dict[str, str] = {}
    for item in items:
        if item in PRESETS:
            for sub in _expand(PRESETS[item]) if PRESETS[item] else []:
                out[sub.partition("=")[0]] = sub
            continue
        out[item.partition("=")[0]] = item
    return list(out.values())


def check_seed(seed: int) -> int:
    """A ``--seed`` (the disturbance realisation's, and every other random draw's)."""
    if not 0 <= seed < 2**63:
        raise ConfigError("seed out of range", where="--seed", why="0 ≤ seed < 2**63")
    return seed


def parse_wind(
    spec: str,
    n: int,
    seed: int = 0,
    *,
    bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
    top: float | None = None,
    heading_deg: float = 0.0,
) -> WindField:
    """Parse a wind spec for ``n`` drones; the same seed gives the same realisation.

    ``bounds`` ((xmin, ymin), (xmax, ymax)) m is the area turbulence must cover
    (the show's footprint); without it the first positions seen size it. ``top`` (m)
    caps the height turbulence is modelled to (drones above feel its top layer).
    ``heading_deg``: the frame's x axis, degrees clockwise from true north (a show's
    ``origin.heading_deg``; 0 for the SITL, whose frame is north-aligned). Bearings in the
    spec are true, so the same spec blows the same way over the ground in either frame.
    """
    text = spec.strip()
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5717D]))
    ctx = _Ctx(n=n, rng=rng, bounds=bounds, top=top, heading_deg=heading_deg)
    comps: list[WindComponent] = []
    # steady (then shear) first so that direction-dependent items can use it.
    items = sorted(_expand(text), key=lambda i: _ORDER.get(i.partition("=")[0], 2))
    for item in items:
        key, sep, value = item.partition("=")
        if key not in COMPONENTS or (not sep and key != "shear"):
            known = ", ".join(sorted(COMPONENTS)) + "; presets " + ", ".join(sorted(PRESETS))
            raise ConfigError(f"unknown wind item {item!r}", where="--wind", why=f"known: {known}")
        comp = COMPONENTS[key](value, ctx)
        if not isinstance(comp, _Zero):
            comps.append(comp)
    return WindField(spec=text or "none", components=comps)
