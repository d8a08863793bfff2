"""``skyform sim --plant autopilot``: the vehicles fly the identified guided response.

ArduCopter shapes a velocity setpoint within WPNAV_ACCEL (2.5 m/s²) and PSC_JERK_XY
(5 m/s³): a 3 m/s step takes about 1.7 s (A/J + Δv/A) where the first-order plant takes
a few tenths; a GUIDED setpoint's acceleration reaches the model as a feed-forward.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from sim.physics.autopilot_model import AutopilotPlant
from sim.physics.plant import MultirotorPlant
from sim.sitl import Flavour, SimFleet
from tests.sim.sitl.stepped import cmd, fleet, run, send, sp

NAN = math.nan
VEL = 0xDC7  # velocity only (ArduPilot: position, velocity, acceleration all-or-nothing)
VEL_ACC = 0xC07  # velocity + acceleration


def _hovering(plant: str) -> SimFleet:
    f = fleet(Flavour.ARDUPILOT, plant=plant)
    assert send(f, cmd(400, 1)) == 0
    assert send(f, cmd(22, 0, 0, 0, NAN, NAN, NAN, 5.0)) == 0
    run(f, 10.0)
    assert f.positions()[0, 2] == pytest.approx(5.0, abs=0.3)
    return f


def _speed_after(f: SimFleet, seconds: float, mask: int) -> float:
    for _ in range(round(seconds / f.dt)):
        send(f, sp(1, mask, vx=3.0))
        f.step()
    return float(f.velocities()[0, 0])


def _ramp_lag(f: SimFleet, feedforward: bool) -> float:
    """Velocity error (m/s) at the end of a 3 s ramp at 1 m/s² north."""
    t0 = f.sim_time
    for _ in range(round(3.0 / f.dt)):
        t = f.sim_time - t0
        m = sp(1, VEL_ACC if feedforward else VEL, vx=t)
        if feedforward:
            m = replace(m, afx=1.0)
        send(f, m)
        f.step()
    return float(f.sim_time - t0 - f.velocities()[0, 0])


def test_the_autopilot_plant_is_acceleration_and_jerk_limited() -> None:
    f = _hovering("autopilot")
    assert isinstance(f.plant, AutopilotPlant)
    early = _speed_after(f, 0.6, VEL)
    assert 0.3 < early < 1.3  # jerk ramp then 2.5 m/s²: about 0.8 m/s at 0.6 s
    assert _speed_after(f, 2.4, VEL) == pytest.approx(3.0, abs=0.25)


def test_the_first_order_plant_answers_far_faster() -> None:
    f = _hovering("multirotor")
    assert isinstance(f.plant, MultirotorPlant)
    assert _speed_after(f, 0.6, VEL) > 2.0


def test_a_setpoints_acceleration_reaches_the_model_as_feed_forward() -> None:
    lag = _ramp_lag(_hovering("autopilot"), feedforward=False)
    lag_ff = _ramp_lag(_hovering("autopilot"), feedforward=True)
    assert lag > 0.3  # about A/J = 0.5 s behind: 0.5 m/s
    assert lag_ff < 0.5 * lag
