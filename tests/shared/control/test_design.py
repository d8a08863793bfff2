"""Gains designed against an autopilot's guided response (shared.control.design)."""

from __future__ import annotations

import math

import pytest

from shared.control.autopilot import AutopilotParams
from shared.control.design import (
    FF_NOISE_MAX,
    AutopilotResponse,
    autopilot_gains,
    phase_margin,
    step1_gain,
)


def test_the_margin_of_a_pure_integrator_is_ninety_degrees() -> None:
    assert phase_margin(2.5, 0.0, 0.0) == pytest.approx(90.0)
    # crossover at k1 with no lag: the delay takes k1·T rad
    assert phase_margin(2.0, 0.0, 0.1) == pytest.approx(90.0 - math.degrees(0.2))


def test_step1_gain_meets_the_margin_asked_and_falls_with_delay() -> None:
    k_fast = step1_gain(0.11, 0.05)
    k_slow = step1_gain(0.11, 0.3)
    assert k_fast == 2.5  # capped: the margin is there at the tuned gain
    assert k_slow < 1.5
    assert phase_margin(k_slow, 0.11, 0.3) == pytest.approx(60.0, abs=0.01)


def test_arducopter_stock_parameters_give_its_shaping_lag_and_limits() -> None:
    p = AutopilotParams.from_params({"WPNAV_ACCEL": 250, "WPNAV_ACCEL_Z": 100, "PSC_JERK_XY": 5})
    r = AutopilotResponse.of(p)
    assert r.lag_xy == pytest.approx(0.5)  # A/J = 2.5 / 5
    assert r.accel_z == pytest.approx(1.0)
    g = autopilot_gains(p, delay_s=0.04, vel_noise_mps=0.03)
    assert g.k2 == 0.0
    assert g.feedforward
    assert (g.accel_xy, g.accel_z, g.jerk_xy) == pytest.approx((2.5, 1.0, 5.0))
    assert g.tau_v == pytest.approx(0.5)
    assert g.delay_s == 0.0  # no observer delay model through the shaped response
    # per axis: the attitude loop (0.1 s) leaves the cap, the throttle loop (0.53 s) not
    assert g.k1 == 2.5
    assert g.k1_z is not None
    assert g.k1_z < 1.2
    assert phase_margin(g.k1_z, r.residual_z + 0.01, 0.04) == pytest.approx(60.0, abs=0.01)
    assert g.boundary == pytest.approx(0.12)  # four σ of the velocity noise
    assert g.L_vel == 2.0  # the observer takes the slow part only


def test_px4_has_no_shaping_its_lag_is_its_velocity_loop() -> None:
    p = AutopilotParams.from_params({"MPC_XY_VEL_P_ACC": 2.0, "MPC_Z_VEL_P_ACC": 4.0}, "px4")
    r = AutopilotResponse.of(p)
    assert r.lag_xy == pytest.approx(0.5)
    assert r.lag_z == pytest.approx(0.25)
    assert math.isinf(r.jerk_xy)


def test_a_noisy_velocity_caps_step1s_gain() -> None:
    """k1·σ_v is the white acceleration the analytic derivative feeds forward: a 1 m-class
    receiver's 10 cm/s velocity takes k1 below the margin's gain, an EKF's 2 cm/s not."""
    p = AutopilotParams.from_params({})
    quiet = autopilot_gains(p, vel_noise_mps=0.02)
    noisy = autopilot_gains(p, vel_noise_mps=0.10)
    assert quiet.k1 == 2.5
    assert noisy.k1 == pytest.approx(FF_NOISE_MAX / 0.10)
    assert noisy.k1_z is not None
    assert noisy.k1_z <= noisy.k1
