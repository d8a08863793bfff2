"""Sensor and link realism between the plant and the controller.

What the controller's side receives, every control step, from the true state (m, m/s,
local frame x north, y east, z up), on two channels:

* **position fixes**: truth + a first-order Gauss–Markov bias (σ_b, correlation time
  τ_b: the slowly wandering error of a GNSS or EKF solution) + white noise σ_p, sampled
  at ``rate_hz`` (0: every control step) and held between samples, delivered
  ``latency_s`` late;
* **velocity** (the autopilot's, and its landed state): truth + white noise σ_v,
  sampled at ``vel_rate_hz`` and delivered ``vel_latency_s`` late (None: the fix's rate
  and latency, the two travelling together).

Vertical figures not given are ``vertical_factor`` (1.5) times the horizontal ones, the
GNSS vertical-to-horizontal ratio. Latencies are applied in whole control steps, the
nearest, a half step rounding up (10 ms at 50 Hz is one 20 ms step, not none);
:attr:`SensorModel.latency_s` is the latency applied. Each reading carries the sample
time of its fix, so an estimator can compare the fix with its own state then and fuse
each fix once (:class:`shared.control.estimator.Estimator`).

The figures and presets are :mod:`shared.sensors`'s.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from shared.control.types import FleetState
from shared.frames import F64
from shared.sensors import (
    SENSORS,
    SPEC_KEYS,
    SensorSpec,
    latency_steps,
    parse_sensor,
    sensor_spec,
)

__all__ = [
    "SENSORS",
    "SPEC_KEYS",
    "Reading",
    "SensorModel",
    "SensorSpec",
    "parse_sensor",
    "sensor_spec",
]


@dataclass(frozen=True)
class Reading:
    """One control step's sensor output.

    ``state``: what the controller's side holds, the latest delivered fix (``pos``), the
    latest delivered velocity and landed state, the paper plant's own velocity state
    (``air_vel``) measured with the velocity's noise; ``fix_t`` s, the sample time of
    that fix; ``vel_t`` s, the sample time of that velocity; ``fix_error`` (N, 3) m, the
    error (fix − truth) of a fix sampled at this step (None when none was), for the
    report's sensor floor.
    """

    state: FleetState
    fix_t: float
    vel_t: float
    fix_error: F64 | None = None


@dataclass
class _Channel:
    """The timing of a sample-and-hold at ``rate`` Hz (0: every step) delivered ``delay``
    control steps late."""

    rate: float
    delay: int
    next_t: float = -math.inf

    def due(self, t: float, held: object) -> bool:
        return held is None or self.rate <= 0 or t >= self.next_t - 1e-9

    def sampled(self, t: float) -> None:
        if self.rate > 0:
            self.next_t = (self.next_t if self.next_t > -math.inf else t) + 1 / self.rate


@dataclass
class SensorModel:
    """Turns true fleet states into measured ones, one control step (``dt`` s) at a time."""

    spec: SensorSpec
    n: int
    dt: float
    rng: np.random.Generator
    _bias: F64 = field(init=False, repr=False)
    _fix: _Channel = field(init=False, repr=False)
    _vel: _Channel = field(init=False, repr=False)
    _held_pos: tuple[float, F64] | None = field(default=None, init=False, repr=False)
    _held_vel: tuple[float, FleetState] | None = field(default=None, init=False, repr=False)
    _pos_q: deque[tuple[float, F64]] = field(init=False, repr=False)
    _vel_q: deque[tuple[float, FleetState]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        s = self.spec
        self._white = s.white_axes
        self._bias_sigma = s.bias_axes
        self._vel_sigma = s.vel_axes
        self._bias = self.rng.normal(0.0, 1.0, (self.n, 3)) * self._bias_sigma
        self._fix = _Channel(s.rate_hz, latency_steps(s.latency_s, self.dt))
        self._vel = _Channel(s.vel_rate, latency_steps(s.vel_latency, self.dt))
        self._pos_q = deque(maxlen=self._fix.delay + 1)
        self._vel_q = deque(maxlen=self._vel.delay + 1)

    @property
    def latency_s(self) -> float:
        """The fix latency applied (s): the spec's, in whole control steps."""
        return self._fix.delay * self.dt

    @property
    def vel_latency_s(self) -> float:
        """The velocity latency applied (s), in whole control steps."""
        return self._vel.delay * self.dt

    @property
    def fix_period_s(self) -> float:
        """Time between fixes (s): the control period where every step brings one."""
        return max(self.dt, 1.0 / self.spec.rate_hz) if self.spec.rate_hz > 0 else self.dt

    @property
    def vel_period_s(self) -> float:
        """Time between velocity samples (s)."""
        r = self.spec.vel_rate
        return max(self.dt, 1.0 / r) if r > 0 else self.dt

    @property
    def perfect(self) -> bool:
        s = self.spec
        return s == SensorSpec() or (
            not self._white.any()
            and not self._bias_sigma.any()
            and not self._vel_sigma.any()
            and s.latency_s == 0
            and s.vel_latency == 0
            and s.rate_hz == 0
            and s.vel_rate == 0
        )

    def measure(self, t: float, true: FleetState) -> FleetState:
        """What the controller receives at time t (s) for the true state ``true``."""
        return self.read(t, true).state

    def read(self, t: float, true: FleetState) -> Reading:
        """The reading at time t (s) for the true state ``true``, with its fix's sample time."""
        if self.perfect:
            return Reading(true, t, t)
        s = self.spec
        phi = math.exp(-self.dt / s.bias_tau)
        self._bias = (
            phi * self._bias
            + self.rng.normal(0.0, math.sqrt(1 - phi * phi), (self.n, 3)) * self._bias_sigma
        )
        err: F64 | None = None
        fix, vel = self._fix, self._vel
        if fix.due(t, self._held_pos):
            err = self._bias + self.rng.normal(0.0, 1.0, (self.n, 3)) * self._white
            self._held_pos = (t, true.pos + err)
            fix.sampled(t)
        if vel.due(t, self._held_vel):
            noise_v = self.rng.normal(0.0, 1.0, (self.n, 3)) * self._vel_sigma
            self._held_vel = (
                t,
                FleetState(
                    pos=true.pos,
                    vel=true.vel + noise_v,
                    on_ground=true.on_ground,
                    # the paper plant's own velocity state, measured with the same noise
                    air_vel=None if true.air_vel is None else true.air_vel + noise_v,
                ),
            )
            vel.sampled(t)
        assert self._held_pos is not None
        assert self._held_vel is not None
        self._pos_q.append(self._held_pos)
        self._vel_q.append(self._held_vel)
        t_fix, pos = self._pos_q[0]
        t_vel, v = self._vel_q[0]
        state = FleetState(pos=pos, vel=v.vel, on_ground=v.on_ground, air_vel=v.air_vel)
        return Reading(state, t_fix, t_vel, err)
