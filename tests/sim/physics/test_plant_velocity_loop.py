"""The multirotor plant's velocity loop reaches its setpoint, as an autopilot's PI loop does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.physics.plant import MultirotorParams, MultirotorPlant


def _fly(params: MultirotorParams, sp: tuple[float, float, float], wind: float) -> np.ndarray:
    """The velocity (m/s, x north, y east, z up) after 20 s at 50 Hz holding ``sp`` in a
    steady ``wind`` (m/s from the south, i.e. along +x)."""
    plant = MultirotorPlant(np.array([[0.0, 0.0, 20.0]]), params)
    v_sp = np.array([sp])
    w = np.array([[wind, 0.0, 0.0]])
    for _ in range(1000):
        plant.step_velocity(0.02, v_sp, w)
    return plant.vel[0].copy()


@pytest.mark.parametrize("wind", [0.0, 5.0, -6.0])
def test_default_velocity_loop_has_no_steady_state_error(wind: float) -> None:
    v = _fly(MultirotorParams(), (1.0, -2.0, 0.5), wind)
    np.testing.assert_allclose(v, [1.0, -2.0, 0.5], atol=2e-3)


def test_without_the_integral_term_drag_leaves_a_steady_error() -> None:
    p = MultirotorParams(integral_time=math.inf)
    v = _fly(p, (1.0, -2.0, 0.0), 0.0)
    ratio = 1.0 / (1.0 + p.tau_xy * p.drag)  # v = v_sp / (1 + τ c_d): 0.92
    np.testing.assert_allclose(v[:2], [ratio, -2.0 * ratio], atol=1e-3)
