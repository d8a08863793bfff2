"""What the agent core asks of the world: typed actions the runner carries out.

The core (:mod:`companion.core`) returns these from ``on_command`` and ``step``; the
runner (:mod:`companion.agent`) applies them to the autopilot, the neighbour link, the
control log and its own tasks, in order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from shared.control.types import Command
from shared.frames import ShowAxes

__all__ = [
    "Action",
    "BeginStart",
    "BindRun",
    "EnterOffboard",
    "Finish",
    "FlightCommand",
    "LogClock",
    "LogRow",
    "RestoreParams",
    "SendState",
    "SetLed",
    "Setpoint",
    "setpoint_of",
]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A guided/offboard setpoint, north-aligned NED: velocity [m/s], with acceleration
    feed-forward [m/s²] and a position [m] from the autopilot's LOCAL_NED origin where
    the law gives them (None: velocity alone)."""

    vel_ned: Vec3
    accel_ned: Vec3 | None = None
    pos_ned: Vec3 | None = None


@dataclass(frozen=True, slots=True)
class FlightCommand:
    """An autopilot mode command (acknowledged: the runner awaits or spawns it)."""

    kind: Literal["land", "hold", "rtl"]


@dataclass(frozen=True, slots=True)
class EnterOffboard:
    """Switch the autopilot to offboard/guided once setpoints stream."""


@dataclass(frozen=True, slots=True)
class SetLed:
    rgb: tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class SendState:
    """This drone's neighbour packet: show time [s], local position [m] and velocity
    [m/s], its state flags (``shared.neighbour_packet.StateFlags``)."""

    show_time: float
    pos: Vec3
    vel: Vec3
    flags: int


@dataclass(frozen=True, slots=True)
class LogRow:
    """One control-log row (the runner adds the loop's jitter and the clock offset)."""

    show_time: float
    phase: str
    pos: np.ndarray
    vel: np.ndarray
    alive: int
    estimate: np.ndarray
    command: np.ndarray


@dataclass(frozen=True, slots=True)
class LogClock:
    """Log the clock offset and the bound it is held to, at ``when``."""

    when: str


@dataclass(frozen=True, slots=True)
class BindRun:
    """Accept only neighbour packets of the run that starts at ``utc`` [s]."""

    utc: float


@dataclass(frozen=True, slots=True)
class BeginStart:
    """Run the start sequence (pre-flight, arm, take-off) for command ``command_id``."""

    command_id: str


@dataclass(frozen=True, slots=True)
class RestoreParams:
    """Put back the autopilot parameters set for the show (none set: nothing to do)."""


@dataclass(frozen=True, slots=True)
class Finish:
    """The run is over (landed, or a one-shot start refused)."""


Action = (
    Setpoint | FlightCommand | EnterOffboard | SetLed | SendState | LogRow | LogClock
    | BindRun | BeginStart | RestoreParams | Finish
)  # fmt: skip


def setpoint_of(cmd: Command, v: Vec3, axes: ShowAxes, home: Vec3) -> Setpoint:
    """The law's command as a setpoint: velocity ``v`` [m/s] alone, with acceleration
    feed-forward (``cmd.accel``), or position + velocity + acceleration (``cmd.position``),
    each turned from the show frame to the autopilot's north-aligned NED by the show's
    ``axes``. A position is also moved to the autopilot's LOCAL_NED origin: the agent
    reads p_show = home + from_ned(p_ned), ``home`` being this slot's planned ground home
    (z = 0) [m] and the autopilot's origin where it booted on that pad, so
    p_ned = to_ned(p_show − home). A non-finite acceleration or position is dropped
    (the velocity alone is sent)."""
    vel = axes.to_ned(v)
    acc, pos = cmd.accel, cmd.position
    a_ned = p_ned = None
    if acc is not None:
        ax, ay, az = float(acc[0, 0]), float(acc[0, 1]), float(acc[0, 2])
        if math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az):
            a_ned = axes.to_ned((ax, ay, az))
    if pos is not None:
        h = home
        px, py, pz = float(pos[0, 0]) - h[0], float(pos[0, 1]) - h[1], float(pos[0, 2]) - h[2]
        if math.isfinite(px) and math.isfinite(py) and math.isfinite(pz):
            p_ned = axes.to_ned((px, py, pz))
    return Setpoint(vel, a_ned, p_ned)
