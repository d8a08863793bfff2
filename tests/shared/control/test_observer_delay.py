"""The velocity observer under measurement delay: 40–80 ms of telemetry latency drove the
super-twisting SMDO into a ~2.4 Hz limit cycle (commands stepping past max_accel, and a
hover command circling at ~0.4 m/s while the drone barely moved)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.control.dsc import FormationController
from shared.control.factory import make_controller
from shared.control.gains import CommandLimits, Gains
from shared.show import compile_show, parse_show
from shared.topology import build_graph
from sim.physics.plant import MultirotorPlant
from sim.physics.sensors import SensorModel, SensorSpec
from tests.support.shows import hover_show


def _fly(gains: Gains, latency_s: float, rate: float) -> tuple[float, float]:
    """Closed loop on the multirotor plant with measurements ``latency_s`` old.

    Returns the share of airborne steps whose commanded-velocity change exceeds
    max_accel·dt, and the mean commanded speed (m/s) in the last 5 s of hover. A
    command with an acceleration feed-forward is judged by the velocity the plant's
    loop then follows, setpoint + τ·feed-forward (the same ring either way).
    """
    show = parse_show(hover_show(n=2, duration=20.0))
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    plant = MultirotorPlant(cs.homes.copy())
    lim = CommandLimits.from_show(show.limits)
    ctrl = make_controller("smdo-dsc", show.drones, gains, lim)
    dt = 1.0 / rate
    rng = np.random.default_rng(0)
    sensors = SensorModel(SensorSpec(latency_s=latency_s), show.drones, dt, rng)
    steps = int(show.duration / dt)
    prev: np.ndarray | None = None
    over = total = 0
    hover: list[float] = []
    for k in range(steps):
        t = k * dt
        ref = cs.reference(t)
        meas = sensors.measure(t, plant.state())
        cmd = ctrl.step(meas, ref, graph.inputs(meas, ref), dt)
        v = np.array(cmd.velocity())
        if cmd.accel is not None:
            v += plant.params.tau_xy * cmd.accel
        if prev is not None and t > 2.0:
            dv = np.linalg.norm(v - prev, axis=1)
            over += int(np.count_nonzero(dv > lim.max_accel * dt + 1e-9))
            total += dv.size
        if t > show.duration - 5.0:
            hover.extend(np.linalg.norm(v, axis=1).tolist())
        prev = v
        plant.step(dt, cmd, np.zeros((show.drones, 3)))
    return over / total, float(np.mean(hover))


@pytest.mark.parametrize(("latency", "rate"), [(0.06, 50.0), (0.08, 25.0)])
def test_latency_does_not_make_the_observer_ring(latency: float, rate: float) -> None:
    """The latency known (the agent measures it, the rehearsal applies it): modelled."""
    over, hover = _fly(Gains(delay_s=latency), latency, rate)
    # old law (|e|^½ inside the layer, no τ_w): 40 % / 0.32 m/s at 60 ms and 50 Hz,
    # 59 % / 0.73 m/s at 80 ms and 25 Hz
    assert over < 0.01
    assert hover < 0.02  # m/s


@pytest.mark.parametrize(("latency", "rate"), [(0.06, 50.0), (0.08, 25.0)])
def test_unmodelled_latency_does_not_ring_either(latency: float, rate: float) -> None:
    """Not modelled, the delay costs a little hover steadiness (3.7 cm/s of command at
    80 ms and 25 Hz: the analytic dū/dt feeds the delayed velocity back) but no ring."""
    over, hover = _fly(Gains(), latency, rate)
    assert over < 0.01
    assert hover < 0.05  # m/s


def test_the_scenario_rings_without_the_filter() -> None:
    """ω̂_V straight into step 2: at 25 Hz two samples of delay still ring, even with
    the observer linear in its boundary layer (the filter is what stops it there)."""
    over, hover = _fly(Gains(tau_w_steps=0.0), 0.08, 25.0)
    assert over > 0.3
    assert hover > 0.2


def test_modelled_delay_alone_stops_the_ring() -> None:
    """With the latency passed as ``delay_s``, the observer's model uses the command the
    delayed measurement answers, and needs no filter."""
    over, hover = _fly(Gains(tau_w_steps=0.0, delay_s=0.08), 0.08, 25.0)
    assert over < 0.01
    assert hover < 0.05


def test_modelled_delay_is_whole_steps_of_the_command_history() -> None:
    g = Gains(delay_s=0.05)
    ctrl = FormationController(1, g, CommandLimits())
    show = parse_show(hover_show(n=1))
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    plant = MultirotorPlant(cs.homes.copy())
    st = plant.state()
    issued = []
    for k in range(6):
        ref = cs.reference(k * 0.02)
        issued.append(ctrl.step(st, ref, graph.inputs(st, ref), 0.02))
    hist = ctrl._hist
    # 0.05 s at 50 Hz is 2.5 steps, a half rounding up: 3 steps back, plus this one.
    assert hist.maxlen == 1 + math.floor(0.05 / 0.02 + 0.5)
    assert list(hist) == issued[-4:]
