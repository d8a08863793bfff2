"""Sensor presets and spec strings, the estimator in the fast rehearsal, the report's
sensor and command figures, and the noise gain of the laws."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

import sim.rehearsal.engine as rehearsal_mod
from shared.control.estimator import Estimator, EstimatorParams
from shared.control.factory import make_controller
from shared.control.gains import CommandLimits, Gains
from shared.errors import ConfigError
from shared.show import compile_show, parse_show
from shared.show.files import load_show
from shared.topology import build_graph
from sim.physics.plant import MultirotorPlant
from sim.physics.sensors import SENSORS, SensorModel, SensorSpec, parse_sensor, sensor_spec
from sim.rehearsal import RehearsalConfig, rehearse
from sim.rehearsal.verdict import MAX_TICKS_AT_LIMIT, judge
from skyform.cli import main
from tests.support.shows import hover_show

DEFAULT = "shows/default.json"


@pytest.mark.parametrize("name", ["none", "ekf", "rtk", "rtk-10hz", "gps"])
def test_every_preset_parses(name: str) -> None:
    assert parse_sensor(name) is SENSORS[name]


def test_the_preset_figures() -> None:
    rtk = SENSORS["rtk"]  # as it always was
    assert (rtk.pos_white, rtk.pos_bias, rtk.bias_tau, rtk.vel_white) == (0.01, 0.015, 60.0, 0.03)
    assert (rtk.rate_hz, rtk.latency_s, rtk.vel_rate, rtk.vel_latency) == (20.0, 0.04, 20.0, 0.04)
    r10 = SENSORS["rtk-10hz"]
    assert r10.white_axes.tolist() == [0.016, 0.016, 0.025]
    assert (r10.rate_hz, r10.latency_s, r10.vel_rate) == (10.0, 0.08, 0.0)
    ekf = SENSORS["ekf"]
    assert ekf.rate_hz == 50.0
    assert 0.02 <= ekf.latency_s <= 0.03
    assert ekf.pos_bias == 0.015
    assert ekf.vel_white == 0.02
    assert ekf.pos_white < 0.01
    assert 0.9 < SENSORS["gps"].pos_sigma < 1.1


def test_a_spec_string_sets_the_figures() -> None:
    s = parse_sensor("rate=10,lat=0.08,sigma_xy=0.016,sigma_z=0.025,bias_xy=0.01,tau=30")
    assert s.white_axes.tolist() == [0.016, 0.016, 0.025]
    assert s.bias_axes.tolist() == pytest.approx([0.01, 0.01, 0.015])  # z follows xy × 1.5
    assert (s.rate_hz, s.latency_s, s.bias_tau) == (10.0, 0.08, 30.0)
    s = parse_sensor("rtk-10hz, lat=0.12")  # a preset first, then overrides
    assert s == SensorSpec(**{**SENSORS["rtk-10hz"].__dict__, "latency_s": 0.12})
    assert sensor_spec("rtk", 0.1).latency_s == 0.1


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("", "empty sensor spec at --sensor"),
        ("bogus", "unknown sensor 'bogus' at --sensor item 1"),
        ("rate=10,wat=1", "unknown sensor key 'wat' at --sensor item 2"),
        ("lat=abc", "lat='abc' is not a number at --sensor item 1 (fix latency, 0..2 s)"),
        ("lat=3", "lat=3 out of range at --sensor item 1 (fix latency, 0..2 s)"),
        ("lat=nan", "lat='nan' is not a number"),
        ("sigma_xy=-1", "sigma_xy=-1 out of range"),
        ("tau=0", "tau=0 out of range"),
        ("rate=0.01", "rate=0.01 out of range"),
        ("rate", "rate has no value at --sensor item 1"),
        ("rate=10,rate=5", "rate given twice at --sensor item 2"),
        ("rate=10,,lat=0.1", "empty item"),
        ("rate=10,gps", "preset 'gps' not first at --sensor item 2"),
    ],
)
def test_a_malformed_spec_is_a_clean_error(
    spec: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ConfigError):
        parse_sensor(spec)
    assert main(["rehearse", DEFAULT, "--sensor", spec, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("skyform rehearse: error: ")
    assert message in err
    assert "(" in err
    assert "Traceback" not in err


def test_fixes_come_at_their_rate_late_and_stamped() -> None:
    """rtk-10hz at 50 Hz: a new fix every 5 steps, stamped with its sample time, 80 ms
    (4 steps) late; the velocity every step, 20 ms (1 step) late."""
    from shared.control.types import FleetState

    m = SensorModel(SENSORS["rtk-10hz"], 1, 0.02, np.random.default_rng(0))
    stamps, vel_t, errs = [], [], 0
    for k in range(30):
        t = 0.02 * k
        st = FleetState(pos=np.full((1, 3), t), vel=np.full((1, 3), t))
        r = m.read(t, st)
        stamps.append(round(r.fix_t, 6))
        vel_t.append(round(r.vel_t, 6))
        errs += r.fix_error is not None
    assert errs == 6  # t = 0, 0.1, …, 0.5
    assert stamps[8:15] == [0.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.2]  # 0.1 s's arrives at 0.18 s
    assert vel_t[1:4] == [0.0, 0.02, 0.04]
    assert m.latency_s == pytest.approx(0.08)
    assert m.vel_latency_s == pytest.approx(0.02)


def test_sensor_none_feeds_the_controller_the_truth(monkeypatch: pytest.MonkeyPatch) -> None:
    """No estimator with a perfect sensor: the controller sees the plant's own state, so
    a calm-sensor rehearsal's figures are the law's alone."""
    seen: list[tuple[Any, Any]] = []
    real_plant, real_ctrl = rehearsal_mod.make_plant, rehearsal_mod.make_controller

    def plant(*a: Any, **kw: Any) -> Any:
        p = real_plant(*a, **kw)
        state = p.state

        def spy(copy: bool = True) -> Any:
            s = state(copy=copy)
            seen.append((s, None))
            return s

        p.state = spy  # type: ignore[method-assign]
        return p

    def ctrl(*a: Any, **kw: Any) -> Any:
        c = real_ctrl(*a, **kw)
        step = c.step

        def spy(state: Any, *rest: Any) -> Any:
            seen[-1] = (seen[-1][0], state)
            return step(state, *rest)

        c.step = spy  # type: ignore[method-assign]
        return c

    monkeypatch.setattr(rehearsal_mod, "make_plant", plant)
    monkeypatch.setattr(rehearsal_mod, "make_controller", ctrl)
    show = parse_show(hover_show(n=3, duration=16.0))
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    fed = [(t, c) for t, c in seen if c is not None]
    assert len(fed) > 100
    assert all(c is t for t, c in fed)
    assert rep["sensor_floor_m"] == 0.0
    assert rep["estimate_error_m"] == 0.0


def test_sensor_none_on_the_grid_stays_at_its_figure() -> None:
    """grid-100 in 6 m/s wind with moderate turbulence: ≤ 1.3 cm, as before the estimator."""
    show = load_show("shows/grid-100.json")
    cfg = RehearsalConfig(wind="steady=6@270,turb=moderate", tau_spread=0.3, record=False)
    rep = rehearse(show, cfg).report.to_json()
    print("grid-100 sensor none tracking rms", rep["tracking_error_m"]["rms"])
    assert rep["tracking_error_m"]["rms"] <= 0.013
    assert rep["separation_violations"] == 0


def test_the_report_gives_the_sensor_floor_and_the_estimate() -> None:
    show = load_show(DEFAULT)
    cfg = RehearsalConfig(sensor="rtk-10hz", wind="steady=5@270", tau_spread=0.3, record=False)
    rep = rehearse(show, cfg).report.to_json()
    floor, est = rep["sensor_floor_m"], rep["estimate_error_m"]
    print(f"floor {floor}, estimate {est}, tracking {rep['tracking_error_m']['rms']}")
    # white 1.6 / 1.6 / 2.5 cm: √(3 · …) ≈ 3.4 cm per fix
    assert floor == pytest.approx(math.sqrt(0.016**2 * 2 + 0.025**2), rel=0.1)
    assert est < 0.5 * floor
    assert 0.0 <= rep["ticks_at_limit"] <= 1.0
    assert 0.0 <= rep["accel_over"] <= 1.0
    assert rep["latency_s"] == pytest.approx(0.08)


def test_the_verdict_fails_a_run_at_its_limits() -> None:
    show = load_show(DEFAULT)
    rep = rehearse(show, RehearsalConfig(record=False)).report.to_json()
    assert judge(rep, show.limits)["pass"] is True
    rep["ticks_at_limit"] = MAX_TICKS_AT_LIMIT + 0.01
    v = judge(rep, show.limits)
    assert v["pass"] is False
    assert any("speed limit on 3.0 % of ticks" in f for f in v["findings"])


def _noise_gain(controller: str, use_estimator: bool, sigma: float = 0.01) -> float:
    """RMS of the command's high-frequency part (m/s) ÷ the position noise σ (m), in
    1/s: a 4-drone hover, calm air, perfect velocity, white position noise every 50 Hz
    step; the high-frequency part is the command less its centred 0.5 s mean."""
    show = parse_show(hover_show(n=4, duration=20.0))
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    dt = 0.02
    plant = MultirotorPlant(cs.homes.copy())
    lim = CommandLimits.from_show(show.limits)
    ctrl = make_controller(controller, show.drones, Gains(), lim)
    spec = SensorSpec(pos_white=sigma, pos_white_z=sigma)
    sensors = SensorModel(spec, show.drones, dt, np.random.default_rng(3))
    w = spec.white_axes
    est = Estimator(
        show.drones,
        EstimatorParams(dt, dt, (float(w[0]), float(w[1]), float(w[2])), (0.0, 0.0, 0.0)),
    )
    cmds = []
    for k in range(int(show.duration / dt)):
        t = k * dt
        ref = cs.reference(t)
        r = sensors.read(t, plant.state())
        meas = r.state
        if use_estimator:
            pos, vel = est.update(meas.vel, r.vel_t, meas.pos, r.fix_t, t)
            meas = type(meas)(pos, vel, meas.on_ground, meas.air_vel)
        cmd = ctrl.step(meas, ref, graph.inputs(meas, ref), dt)
        cmds.append(np.array(cmd.velocity()))
        plant.step(dt, cmd, np.zeros((show.drones, 3)))
    c = np.array(cmds)[int(6.0 / dt) :]  # the hover, after the climb and settling
    win = 25
    kernel = np.ones(win) / win
    smooth = np.apply_along_axis(lambda x: np.convolve(x, kernel, mode="same"), 0, c)
    hf = (c - smooth)[win:-win]
    return math.sqrt(float((hf**2).sum(axis=2).mean())) / (sigma * math.sqrt(3))


def test_noise_gain_of_the_laws_with_and_without_the_estimator() -> None:
    """Measured and printed for the law's designers; asserted only that the estimator
    takes most of the noise out of every law's command."""
    gains = {(c, e): _noise_gain(c, e) for c in ("smdo-dsc", "pd") for e in (False, True)}
    for (c, e), g in gains.items():
        print(f"noise gain {c:>8} {'with' if e else 'without':>7} estimator: {g:6.2f} 1/s")
    for c in ("smdo-dsc", "pd"):
        assert gains[(c, True)] < 0.5 * gains[(c, False)]
    assert 0.5 < gains[("pd", False)] < 3.0  # about kp (1.5 1/s) of white noise
