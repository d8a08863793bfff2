"""Sensor figures: what a position source delivers, as an operator names it.

Pure data (no I/O): the rehearsal's sensor model (:mod:`sim.physics.sensors`) and the SITL apply
them to the truth, the agent's estimator (:mod:`shared.control.estimator`) is tuned from
them. Units SI: σ in m (position) and m/s (velocity), τ_b in s, rates in Hz, latencies in s.
Vertical figures not given are ``vertical_factor`` (1.5) times the horizontal ones, the
GNSS vertical-to-horizontal ratio.

Presets (``--sensor NAME``; σ per axis, horizontal / vertical; CEP = 1.18 σ for a
circular Gaussian):

* ``none``: perfect and immediate (the controller sees the truth, no estimator runs).
* ``ekf``: an autopilot's EKF output streamed at 50 Hz (LOCAL_POSITION_NED at the loop
  rate, an RTK receiver aiding it): white 3 / 4.5 mm, a bias of 1.5 / 2.25 cm wandering
  with τ_b = 30 s, velocity 2 / 3 cm/s, 25 ms latency (20 ms applied at 50 Hz). Source:
  ArduPilot EKF3 runs its fusion on a delayed time horizon and an output predictor
  carries the state to the current IMU time, so what the autopilot streams is current,
  smooth and follows the receiver's own slowly wandering solution (the copter defaults
  EK3_POSNE_M_NSE 0.5 m and EK3_VELNE_M_NSE 0.3 m/s are floors on what the receiver
  reports, not the output's noise); 20–30 ms is the link and scheduling delay of a
  50 Hz stream. τ_b = 30 s is assumed (minutes-long multipath and atmosphere errors,
  smoothed by the filter's own few-second fusion), not measured.
* ``rtk``: σ_p 1 cm, σ_b 1.5 cm over 60 s (≈ 1.8 cm per axis in all), σ_v 3 cm/s, 20 Hz,
  40 ms, fix and velocity together. Source: u-blox ZED-F9P datasheet, RTK 0.01 m + 1 ppm
  CEP horizontal (0.01 m + 1 ppm R50 vertical), velocity 0.05 m/s, up to 20 Hz RTK
  navigation rate; the bias is the fixed solution's slow wander over a minute.
* ``rtk-10hz``: the same receiver at 10 Hz into the companion over a link: fixes of
  white 1.6 / 2.5 cm σ, 10 Hz, 80 ms latency; the velocity the autopilot's own at the
  loop rate (2 / 3 cm/s, 20 ms, as ``ekf``). Source: the ZED-F9P figures above at the
  rate many setups run it (10 Hz) and a measured-looking end-to-end latency (the
  receiver's navigation epoch to the companion: solution time + serial + MAVLink).
* ``gps``: a standard single-band receiver with SBAS, ≈ 1 m class: white 0.3 m, bias
  0.95 m over 60 s (≈ 1 m per axis, 1.2 m CEP), 10 Hz, 100 ms; velocity the autopilot's
  at the loop rate, 0.1 m/s, 20 ms. Source: u-blox NEO-M9N datasheet, 1.5 m CEP (1.0 m
  with SBAS), velocity 0.05 m/s, 10 Hz with four constellations (25 Hz with one); the
  0.1 m/s is an EKF velocity aided by such a receiver.

A spec string (``--sensor rate=10,lat=0.08,sigma_xy=0.016,sigma_z=0.025``) sets the
figures by key, starting from ``none``, or from a preset named first
(``rtk-10hz,lat=0.12``); see :data:`SPEC_KEYS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from shared.errors import ConfigError
from shared.frames import F64

__all__ = [
    "SENSORS",
    "SPEC_KEYS",
    "SensorSpec",
    "latency_steps",
    "parse_sensor",
    "sensor_spec",
    "velocity_delay_s",
]


@dataclass(frozen=True)
class SensorSpec:
    """Sensor figures: σ in m (position) and m/s (velocity), τ_b in s, rates in Hz (0 =
    every control step), latencies in s; a ``_z`` figure None is ``vertical_factor``
    times its horizontal one; ``vel_rate_hz`` / ``vel_latency_s`` None are the fix's."""

    pos_white: float = 0.0
    pos_bias: float = 0.0
    bias_tau: float = 60.0
    vel_white: float = 0.0
    vertical_factor: float = 1.5
    rate_hz: float = 0.0
    latency_s: float = 0.0
    pos_white_z: float | None = None
    pos_bias_z: float | None = None
    vel_white_z: float | None = None
    vel_rate_hz: float | None = None
    vel_latency_s: float | None = None

    @property
    def pos_sigma(self) -> float:
        """Total horizontal position σ per axis (m)."""
        return math.hypot(self.pos_white, self.pos_bias)

    def _axes(self, xy: float, z: float | None) -> F64:
        return np.array([xy, xy, self.vertical_factor * xy if z is None else z])

    @property
    def white_axes(self) -> F64:
        """White σ of a fix per axis (3,) m."""
        return self._axes(self.pos_white, self.pos_white_z)

    @property
    def bias_axes(self) -> F64:
        """Gauss–Markov bias σ per axis (3,) m."""
        return self._axes(self.pos_bias, self.pos_bias_z)

    @property
    def vel_axes(self) -> F64:
        """White σ of a velocity sample per axis (3,) m/s."""
        return self._axes(self.vel_white, self.vel_white_z)

    @property
    def vel_rate(self) -> float:
        return self.rate_hz if self.vel_rate_hz is None else self.vel_rate_hz

    @property
    def vel_latency(self) -> float:
        return self.latency_s if self.vel_latency_s is None else self.vel_latency_s


_VEL_EKF = {"vel_white": 0.02, "vel_white_z": 0.03, "vel_rate_hz": 0.0, "vel_latency_s": 0.02}

SENSORS: dict[str, SensorSpec] = {
    "none": SensorSpec(),
    "ekf": SensorSpec(0.003, 0.015, 30.0, 0.02, 1.5, 50.0, 0.025),
    "rtk": SensorSpec(0.01, 0.015, 60.0, 0.03, 1.5, 20.0, 0.04),
    "rtk-10hz": SensorSpec(
        pos_white=0.016, pos_white_z=0.025, rate_hz=10.0, latency_s=0.08, **_VEL_EKF
    ),
    "gps": SensorSpec(0.3, 0.95, 60.0, 0.10, 1.5, 10.0, 0.10, vel_rate_hz=0.0, vel_latency_s=0.02),
}


@dataclass(frozen=True)
class _Key:
    """A spec key: the :class:`SensorSpec` field it sets, what it is with its range (the
    error message's why), and the range (``lo`` excluded where ``open_lo``)."""

    field: str
    why: str
    lo: float
    hi: float
    open_lo: bool = False


_RATE = "0 (every control step) or 0.1..1000 Hz"
SPEC_KEYS: dict[str, _Key] = {
    "rate": _Key("rate_hz", f"fix rate, {_RATE}", 0.0, 1000.0),
    "lat": _Key("latency_s", "fix latency, 0..2 s", 0.0, 2.0),
    "sigma_xy": _Key("pos_white", "white σ of a fix, horizontal, 0..100 m", 0.0, 100.0),
    "sigma_z": _Key("pos_white_z", "white σ of a fix, vertical, 0..100 m", 0.0, 100.0),
    "bias_xy": _Key("pos_bias", "wandering bias σ, horizontal, 0..100 m", 0.0, 100.0),
    "bias_z": _Key("pos_bias_z", "wandering bias σ, vertical, 0..100 m", 0.0, 100.0),
    "tau": _Key("bias_tau", "bias correlation time, 0 < τ ≤ 100000 s", 0.0, 1e5, True),
    "vel_xy": _Key("vel_white", "velocity σ, horizontal, 0..10 m/s", 0.0, 10.0),
    "vel_z": _Key("vel_white_z", "velocity σ, vertical, 0..10 m/s", 0.0, 10.0),
    "vel_rate": _Key("vel_rate_hz", f"velocity rate, {_RATE}", 0.0, 1000.0),
    "vel_lat": _Key("vel_latency_s", "velocity latency, 0..2 s", 0.0, 2.0),
}
"""The keys of a ``--sensor`` spec string: ``key=value`` items joined by commas."""

_Z_OF = {"pos_white": "pos_white_z", "pos_bias": "pos_bias_z", "vel_white": "vel_white_z"}
_WHERE = "--sensor"


def _number(key: str, value: str, item: int) -> float:
    spec = SPEC_KEYS[key]
    why = spec.why
    try:
        x = float(value)
    except ValueError:
        x = math.nan
    if "_" in value or not math.isfinite(x):
        raise ConfigError(f"{key}={value!r} is not a number", where=f"{_WHERE} item {item}",
                          why=why)  # fmt: skip
    low = x <= spec.lo if spec.open_lo else x < spec.lo
    if low or x > spec.hi or (key.endswith("rate") and 0 < x < 0.1):
        raise ConfigError(f"{key}={value} out of range", where=f"{_WHERE} item {item}", why=why)
    return x


def parse_sensor(text: str) -> SensorSpec:
    """A preset name or a spec string (``[PRESET,]key=value,…``, :data:`SPEC_KEYS`) as a
    :class:`SensorSpec`; anything else is a :class:`ConfigError` naming the item and why."""
    spec = text.strip()
    if spec in SENSORS:
        return SENSORS[spec]
    presets = ", ".join(SENSORS)
    if not spec:
        raise ConfigError(
            "empty sensor spec", where=_WHERE, why=f"a preset ({presets}) or key=value items"
        )
    items = [i.strip() for i in spec.split(",")]
    base = SensorSpec()
    start = 0
    if items[0] in SENSORS:
        base, start = SENSORS[items[0]], 1
    changes: dict[str, float] = {}
    seen: set[str] = set()
    for k, item in enumerate(items[start:], start=start + 1):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not item:
            raise ConfigError(f"empty item in {spec!r}", where=f"{_WHERE} item {k}",
                              why="items are joined by single commas")  # fmt: skip
        if item in SENSORS:
            raise ConfigError(f"preset {item!r} not first", where=f"{_WHERE} item {k}",
                              why="a preset may only start the spec")  # fmt: skip
        if key not in SPEC_KEYS:
            raise ConfigError(
                f"unknown sensor key {key!r}" if sep else f"unknown sensor {item!r}",
                where=f"{_WHERE} item {k}",
                why=f"presets {presets}; keys {', '.join(SPEC_KEYS)}",
            )
        if not sep or not value.strip():
            raise ConfigError(f"{key} has no value", where=f"{_WHERE} item {k}",
                              why=f"expected {key}=NUMBER: {SPEC_KEYS[key].why}")  # fmt: skip
        if key in seen:
            raise ConfigError(f"{key} given twice", where=f"{_WHERE} item {k}",
                              why="each key once")  # fmt: skip
        seen.add(key)
        changes[SPEC_KEYS[key].field] = _number(key, value.strip(), k)
    # A horizontal figure given without its vertical one: the vertical follows it.
    for xy, z in _Z_OF.items():
        if xy in changes and z not in changes:
            changes[z] = base.vertical_factor * changes[xy]
    return replace(base, **changes)


def sensor_spec(name: str, latency_s: float | None = None) -> SensorSpec:
    """A preset or spec string (:func:`parse_sensor`), optionally with its fix latency (s)
    replaced (and the velocity's, where it travels with the fix)."""
    s = parse_sensor(name)
    if latency_s is not None:
        if not 0.0 <= latency_s <= 2.0:
            raise ConfigError("latency out of range", where="--latency", why="0..2 s")
        s = replace(s, latency_s=latency_s)
    return s


def latency_steps(latency_s: float, dt: float) -> int:
    """A latency (s) in whole control steps of ``dt`` s, the nearest, a half step up."""
    # Half up, not round()'s half to even (which made 10 ms at 50 Hz no latency at
    # all); the 1e-9 keeps 0.03 / 0.02 = 1.4999999999999998 on its half step.
    return math.floor(latency_s / dt + 0.5 + 1e-9)


def velocity_delay_s(spec: SensorSpec, dt: float) -> float:
    """The delay (s) of the velocity a controller is given through the estimator (whose
    position is current at the loop time): the velocity's latency in whole control steps
    of ``dt`` s, plus half its sample-and-hold where samples are held past a step."""
    period = max(dt, 1.0 / spec.vel_rate) if spec.vel_rate > 0 else dt
    held = period if period > dt else 0.0
    return latency_steps(spec.vel_latency, dt) * dt + 0.5 * held
