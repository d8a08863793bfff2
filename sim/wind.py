"""Wind and disturbance fields for the plants: air velocity (m/s) at each drone.

A wind spec is a preset name or ``key=value`` items joined by commas:

* ``steady=SPEED@FROM_DEG``: steady wind, m/s, meteorological direction
  (the direction it blows *from*, degrees clockwise from north);
* ``sine=AMP@HZ``: a sinusoidal gust along the steady wind's direction (east
  if there is none), amplitude m/s, frequency Hz, each drone with its own
  seeded phase;
* ``rand=SIGMA``: seeded Gauss–Markov gusts per drone, σ m/s, 2 s correlation.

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
from shared.frames import F64

__all__ = [
    "COMPONENTS",
    "PRESETS",
    "RandomGusts",
    "SineGust",
    "SteadyWind",
    "WindComponent",
    "WindField",
    "parse_wind",
]


class WindComponent(Protocol):
    def velocity(self, t: float, pos: F64) -> F64: ...


def _from_direction(from_deg: float) -> F64:
    """Unit vector the wind blows *towards*, local frame, for a 'from' direction."""
    a = math.radians(from_deg)
    return np.array([-math.cos(a), -math.sin(a), 0.0])


@dataclass
class SteadyWind:
    speed: float
    from_deg: float

    def velocity(self, t: float, pos: F64) -> F64:
        return np.broadcast_to(self.speed * _from_direction(self.from_deg), pos.shape).copy()


@dataclass
class SineGust:
    amp: float
    hz: float
    direction: F64
    phase: F64

    def velocity(self, t: float, pos: F64) -> F64:
        s = self.amp * np.sin(2 * math.pi * self.hz * t + self.phase)
        return s[:, None] * self.direction[None, :]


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

    def velocity(self, t: float, pos: F64) -> F64:
        out = np.zeros_like(pos, dtype=np.float64)
        for c in self.components:
            out += c.velocity(t, pos)
        return out


@dataclass
class _Ctx:
    n: int
    rng: np.random.Generator
    steady: SteadyWind | None = None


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
    ctx.steady = SteadyWind(speed, frm)
    return ctx.steady


def _sine(value: str, ctx: _Ctx) -> WindComponent:
    amp, hz = _pair("sine", value)
    if amp < 0 or hz <= 0 or hz > 20:
        raise ConfigError("sine gust out of range", where="--wind", why="AMP ≥ 0, 0 < HZ ≤ 20")
    direction = _from_direction(ctx.steady.from_deg) if ctx.steady else np.array([0.0, 1.0, 0.0])
    return SineGust(amp, hz, direction, ctx.rng.uniform(0, 0.5, ctx.n))


def _rand(value: str, ctx: _Ctx) -> WindComponent:
    sigma = _num("rand", value)
    if sigma < 0 or sigma > 20:
        raise ConfigError("random gust σ out of range", where="--wind", why="0..20 m/s")
    return RandomGusts(sigma, ctx.rng)


COMPONENTS: dict[str, Callable[[str, _Ctx], WindComponent]] = {
    "steady": _steady,
    "sine": _sine,
    "rand": _rand,
}
PRESETS: dict[str, str] = {"none": "", "calm": ""}


def parse_wind(spec: str, n: int, seed: int = 0) -> WindField:
    """Parse a wind spec for ``n`` drones; the same seed gives the same realisation."""
    text = spec.strip()
    expanded = PRESETS.get(text, text)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5717D]))
    ctx = _Ctx(n=n, rng=rng)
    comps: list[WindComponent] = []
    # steady first so that direction-dependent items can use it, whatever the order.
    items = [i.strip() for i in expanded.split(",") if i.strip()]
    items.sort(key=lambda i: 0 if i.startswith("steady=") else 1)
    for item in items:
        if item in PRESETS:
            sub = parse_wind(item, n, seed)
            comps.extend(sub.components)
            continue
        key, sep, value = item.partition("=")
        if not sep or key not in COMPONENTS:
            known = ", ".join(sorted(COMPONENTS)) + "; presets " + ", ".join(sorted(PRESETS))
            raise ConfigError(f"unknown wind item {item!r}", where="--wind", why=f"known: {known}")
        comps.append(COMPONENTS[key](value, ctx))
    return WindField(spec=text or "none", components=comps)
