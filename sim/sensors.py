"""Sensor and link realism between the plant and the controller.

What the controller sees is the true state (m, m/s, local frame x north, y east,
z up) plus:

* position error = a first-order Gauss–Markov bias (σ_b, correlation τ_b; the
  slowly wandering error of a GNSS fix) + white noise σ_p; vertical errors are
  ``vertical_factor`` times the horizontal ones;
* white velocity noise σ_v (Doppler velocity);
* a sample-and-hold at the sensor rate (zero-order hold between fixes) and a
  telemetry latency (whole control steps, the nearest to the latency asked for, a
  half step rounding up: 10 ms at 50 Hz is one 20 ms step, not none; the controller
  acts on old data; :attr:`SensorModel.latency_s` is the latency applied).

Presets (``--sensor``): ``none`` (perfect, immediate); ``rtk`` (σ_p 1 cm,
σ_b 1.5 cm over 60 s → ~2 cm total, σ_v 3 cm/s, 20 Hz, 40 ms latency) and
``gps`` (σ_p 0.3 m, σ_b 0.95 m over 60 s → ~1 m total, σ_v 0.1 m/s, 10 Hz,
100 ms latency). The command itself is held over each control period by the
plant (the control-rate zero-order hold).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from shared.control.types import FleetState
from shared.errors import ConfigError
from shared.frames import F64

__all__ = ["SENSORS", "SensorModel", "SensorSpec", "sensor_spec"]


@dataclass(frozen=True)
class SensorSpec:
    """Noise (m, m/s), correlation time (s), rate (Hz, 0 = every step), latency (s)."""

    pos_white: float = 0.0
    pos_bias: float = 0.0
    bias_tau: float = 60.0
    vel_white: float = 0.0
    vertical_factor: float = 1.5
    rate_hz: float = 0.0
    latency_s: float = 0.0

    @property
    def pos_sigma(self) -> float:
        """Total horizontal position σ (m)."""
        return math.hypot(self.pos_white, self.pos_bias)


SENSORS: dict[str, SensorSpec] = {
    "none": SensorSpec(),
    "rtk": SensorSpec(0.01, 0.015, 60.0, 0.03, 1.5, 20.0, 0.04),
    "gps": SensorSpec(0.3, 0.95, 60.0, 0.10, 1.5, 10.0, 0.10),
}


def sensor_spec(name: str, latency_s: float | None = None) -> SensorSpec:
    """A preset by name, optionally with its latency (s) replaced."""
    if name not in SENSORS:
        raise ConfigError(
            f"unknown sensor {name!r}", where="--sensor", why="one of " + ", ".join(SENSORS)
        )
    s = SENSORS[name]
    if latency_s is not None:
        if not 0.0 <= latency_s <= 2.0:
            raise ConfigError("latency out of range", where="--latency", why="0..2 s")
        s = replace(s, latency_s=latency_s)
    return s


@dataclass
class SensorModel:
    """Turns true fleet states into measured ones, one control step (``dt`` s) at a time."""

    spec: SensorSpec
    n: int
    dt: float
    rng: np.random.Generator
    _bias: F64 = field(init=False, repr=False)
    _held: FleetState | None = field(default=None, init=False, repr=False)
    _queue: deque[FleetState] = field(init=False, repr=False)
    _next_fix: float = field(default=-math.inf, init=False, repr=False)

    def __post_init__(self) -> None:
        s = self.spec
        self._axis = np.array([1.0, 1.0, s.vertical_factor])
        self._bias = self.rng.normal(0.0, 1.0, (self.n, 3)) * s.pos_bias * self._axis
        # Half up, not round()'s half to even (which made 10 ms at 50 Hz no latency at
        # all); the 1e-9 keeps 0.03 / 0.02 = 1.4999999999999998 on its half step.
        self._delay = math.floor(s.latency_s / self.dt + 0.5 + 1e-9)
        self._queue = deque(maxlen=self._delay + 1)

    @property
    def latency_s(self) -> float:
        """The latency applied (s): the spec's, in whole control steps."""
        return self._delay * self.dt

    @property
    def perfect(self) -> bool:
        s = self.spec
        return s == SensorSpec() or (
            s.pos_sigma == 0 and s.vel_white == 0 and s.latency_s == 0 and s.rate_hz == 0
        )

    def measure(self, t: float, true: FleetState) -> FleetState:
        """What the controller receives at time t (s) for the true state ``true``."""
        if self.perfect:
            return true
        s = self.spec
        phi = math.exp(-self.dt / s.bias_tau)
        self._bias = (
            phi * self._bias
            + self.rng.normal(0.0, s.pos_bias * math.sqrt(1 - phi * phi), (self.n, 3)) * self._axis
        )
        if self._held is None or s.rate_hz <= 0 or t >= self._next_fix - 1e-9:
            noise_p = self.rng.normal(0.0, s.pos_white, (self.n, 3)) * self._axis
            noise_v = self.rng.normal(0.0, s.vel_white, (self.n, 3)) * self._axis
            self._held = FleetState(
                pos=true.pos + self._bias + noise_p,
                vel=true.vel + noise_v,
                on_ground=true.on_ground,
                # the seed plant's own velocity state, measured with the same noise
                air_vel=None if true.air_vel is None else true.air_vel + noise_v,
            )
            if s.rate_hz > 0:
                self._next_fix = (
                    self._next_fix if self._next_fix > -math.inf else t
                ) + 1 / s.rate_hz
        self._queue.append(self._held)
        return self._queue[0]
