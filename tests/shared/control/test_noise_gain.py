"""Position noise through the law: how much of a fix's noise reaches the command.

Step 1's desired velocity u_d contains −k1·x_meas; differentiating it through the DSC
filter (τ_f 0.05 s) multiplied white position noise about 26× into the command (m/s per
m of σ) at 50 Hz. Its derivative is now analytic (the measured velocity stands for ẋ),
and the command carries the acceleration as a feed-forward.
"""

from __future__ import annotations

import numpy as np
import pytest

from shared.control.dsc import FormationController, desired_accel
from shared.control.gains import CommandLimits, Gains
from shared.control.types import FleetState, NeighbourInputs, Reference
from shared.show import compile_show, parse_show
from shared.topology import build_graph
from sim.physics.plant import MultirotorPlant
from sim.physics.sensors import SensorModel, SensorSpec
from tests.support.shows import hover_show


def noise_gain(gains: Gains, sigma: float = 0.02, seconds: float = 30.0) -> float:
    """RMS of the command's fluctuation ÷ σ of white position noise (1/s), hovering.

    The command is what the plant's velocity loop follows: the setpoint plus τ times its
    acceleration feed-forward."""
    show = parse_show(hover_show(n=1, duration=seconds))
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    plant = MultirotorPlant(cs.reference(0.0).pos.copy())
    lim = CommandLimits.from_show(show.limits)
    ctrl = FormationController(1, gains, lim)
    dt = 0.02
    rng = np.random.default_rng(1)
    sensors = SensorModel(SensorSpec(pos_white=sigma, vertical_factor=1.0), 1, dt, rng)
    seen = []
    for k in range(int(seconds / dt)):
        t = k * dt
        ref = cs.reference(t)
        meas = sensors.measure(t, plant.state())
        cmd = ctrl.step(meas, ref, graph.inputs(meas, ref), dt)
        v = np.array(cmd.velocity()[0])
        if cmd.accel is not None:
            v += plant.params.tau_xy * cmd.accel[0]
        if t > 18.0:  # the morph is over at 15 s: a steady hover
            seen.append(v)
        plant.step(dt, cmd, np.zeros((1, 3)))
    hf = np.array(seen) - np.mean(seen, axis=0)
    return float(np.sqrt(np.mean(np.sum(hf * hf, axis=1))) / sigma)


@pytest.mark.parametrize("feedforward", [True, False])
def test_position_noise_is_not_differentiated_into_the_command(feedforward: bool) -> None:
    # 26.3 with the filtered derivative of u_d; 4.4 with the analytic one (k1 τ_v k2).
    assert noise_gain(Gains(feedforward=feedforward)) < 6.0


def test_the_autopilots_own_step_2_passes_less_noise() -> None:
    # k2 = 0: the setpoint is ū itself, noise gain about k1 (2.3 measured)
    assert noise_gain(Gains(k2=0.0)) < 3.0


def test_the_analytic_derivative_is_that_of_the_desired_velocity() -> None:
    """desired_accel against a finite difference of u_d along a consistent trajectory."""
    rng = np.random.default_rng(3)
    n, k, k1, h = 3, 2, 2.5, 1e-6
    x0, v, a = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    xn0, vn = rng.normal(size=(n, k, 3)), rng.normal(size=(n, k, 3))
    w = np.array([[1.0, 0.5], [0.0, 1.0], [0.0, 0.0]])
    pin = np.array([1.0, 0.0, 0.0])

    def at(t: float) -> tuple[FleetState, Reference, NeighbourInputs]:
        r = x0 + v * t + 0.5 * a * t * t
        rv = v + a * t
        state = FleetState(r + 0.3 + 0.2 * t, rv + 0.2)  # off the plan, at constant offset rate
        rn = xn0 + vn * t  # neighbours' plans; flown with a constant velocity error
        nb = NeighbourInputs(rn + 0.1 * t, vn + 0.1, rn, vn, w, pin)
        ref = Reference(r, rv, a, r[0], rv[0], np.zeros((n, 3)), np.zeros((n, 3)))
        return state, ref, nb

    from shared.control.dsc import desired_velocity

    fd = (desired_velocity(*at(h), k1) - desired_velocity(*at(-h), k1)) / (2 * h)
    np.testing.assert_allclose(desired_accel(*at(0.0), k1), fd, atol=1e-5)
