"""Super-twisting SMDO: finite-time convergence on known disturbances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.control.smdo import SuperTwistingObserver


def _run(fn: str, disturbance, L: float, T: float = 6.0, dt: float = 1e-3):
    """Plant ẋ = u + ω(t) with a known input u, observed by the STA bank."""
    obs = SuperTwistingObserver(
        1, np.array([1.5 * math.sqrt(L)]), np.array([1.1 * L]), fn=fn, boundary=1e-3
    )
    x = np.zeros((1, 1))
    obs.reset(x)
    errs = []
    for k in range(int(T / dt)):
        t = k * dt
        u = np.array([[math.sin(0.7 * t)]])
        est = obs.correct(x, dt)
        errs.append((t, float(est[0, 0] - disturbance(t))))
        obs.predict(u, dt)
        x = x + dt * (u + disturbance(t))
    return np.array(errs)


@pytest.mark.parametrize("fn", ["sgn", "sat", "tanh"])
def test_constant_disturbance_converges_in_finite_time(fn: str) -> None:
    e = _run(fn, lambda t: 2.0, L=4.0)
    late = np.abs(e[e[:, 0] > 3.0, 1])
    assert late.max() < 0.05
    # The first instants really are wrong: the estimate starts at 0.
    assert abs(e[0, 1]) > 1.9


def test_sinusoidal_disturbance_tracked() -> None:
    # |dω/dt| ≤ 1.5·2 = 3 < L = 6
    e = _run("sat", lambda t: 1.5 * math.sin(2.0 * t), L=6.0, T=10.0)
    late = np.abs(e[e[:, 0] > 4.0, 1])
    assert late.max() < 0.1


def test_frozen_channels_hold_their_estimate() -> None:
    obs = SuperTwistingObserver(2, np.ones(1), np.ones(1))
    obs.reset(np.zeros((2, 1)), estimate=np.array([[0.5], [0.5]]))
    frozen = np.array([[True], [False]])
    obs.update(np.array([[3.0], [3.0]]), np.zeros((2, 1)), 0.01, frozen)
    assert obs.estimate[0, 0] == 0.5
    assert obs.x_hat[0, 0] == 3.0
    assert obs.estimate[1, 0] != 0.5


def test_angle_channel_wraps() -> None:
    obs = SuperTwistingObserver(1, np.ones(1), np.ones(1), angle=np.array([True]))
    obs.reset(np.array([[math.pi - 0.01]]))
    obs.update(np.array([[-math.pi + 0.01]]), np.zeros((1, 1)), 0.01)
    # The error is 0.02 rad across the cut, not 2π - 0.02.
    assert abs(obs.estimate[0, 0]) < 0.05
