"""Closed-loop behaviour of the control core on the plants (asserting numbers)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.control.factory import make_controller
from shared.control.gains import CommandLimits, Gains
from shared.control.types import FleetState
from shared.errors import TopologyError
from shared.show import compile_show, parse_show
from shared.show.model import EdgesTopology
from shared.topology import build_graph
from sim.physics.plant import MultirotorPlant
from sim.rehearsal import RehearsalConfig, rehearse
from tests.support.shows import hover_show, line_show


@pytest.mark.parametrize("n", [1, 5])
def test_converges_on_nominal_multirotor(n: int) -> None:
    r = rehearse(parse_show(line_show(heading_deg=30.0, n=n)), RehearsalConfig(settle_s=5.0))
    assert r.report.tracking_error_m["rms"] < 0.05
    assert r.report.formation_error_m["max"] < 0.1


def test_converges_on_seed_plant_level_flight() -> None:
    cfg = RehearsalConfig(plant="paper", settle_s=5.0)
    r = rehearse(parse_show(line_show(heading_deg=90.0, n=5)), cfg)
    assert r.report.tracking_error_m["rms"] < 0.15


def test_due_east_is_finite_and_tracks() -> None:
    """χ = 90°: the paper's per-axis law divides by cos χ; the robust form does not."""
    show = parse_show(line_show(heading_deg=90.0))
    r = rehearse(show, RehearsalConfig(wind="steady=3@0", settle_s=3.0))
    assert np.isfinite(r.positions).all()
    assert r.report.tracking_error_m["max"] < 0.05
    literal = rehearse(show, RehearsalConfig(controller="paper", settle_s=3.0))
    assert literal.report.tracking_error_m["rms"] > 10 * r.report.tracking_error_m["rms"]


def test_hover_and_slow_morph_with_position_noise() -> None:
    show = parse_show(hover_show())
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    plant = MultirotorPlant(cs.homes.copy())
    ctrl = make_controller("smdo-dsc", show.drones, Gains(), CommandLimits.from_show(show.limits))
    rng = np.random.default_rng(1)
    dt, errs = 0.02, []
    for k in range(int(show.duration / dt)):
        t = k * dt
        ref = cs.reference(t)
        true = plant.state()
        meas = FleetState(
            pos=true.pos + rng.normal(0, 0.02, true.pos.shape),
            vel=true.vel + rng.normal(0, 0.05, true.vel.shape),
            on_ground=true.on_ground,
        )
        cmd = ctrl.step(meas, ref, graph.inputs(meas, ref), dt)
        assert np.isfinite(cmd.speed).all()
        assert np.isfinite(cmd.chi).all()
        plant.step(dt, cmd, np.zeros((show.drones, 3)))
        if t > 2:
            errs.append(np.linalg.norm(true.pos - ref.pos, axis=1))
    e = np.array(errs)
    assert np.sqrt((e**2).mean()) < 0.08
    assert e.max() < 0.3


def test_commands_respect_limits() -> None:
    show = parse_show(line_show(n=3))
    lim = CommandLimits(max_speed_xy=1.0, max_speed_up=0.5, max_speed_down=0.4, max_accel=2.0)
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    for name in ("smdo-dsc", "dsc", "pd", "paper"):
        ctrl = make_controller(name, 3, Gains(), lim)
        st = FleetState(pos=cs.homes - np.array([0.0, 0.0, 5.0]), vel=np.zeros((3, 3)))
        for k in range(50):
            ref = cs.reference(10.0 + k * 0.02)
            v = ctrl.step(st, ref, graph.inputs(st, ref), 0.02).velocity()
            assert np.hypot(v[:, 0], v[:, 1]).max() <= 1.0 + 1e-9
            assert v[:, 2].max() <= 0.5 + 1e-9
            assert v[:, 2].min() >= -0.4 - 1e-9


def test_smdo_dsc_beats_baselines_in_wind() -> None:
    show = parse_show(line_show(heading_deg=45.0, n=4))
    wind = "steady=5@270,sine=1@0.2"
    rms = {
        c: rehearse(show, RehearsalConfig(controller=c, wind=wind, settle_s=5.0)).report.to_json()[
            "tracking_error_m"
        ]["rms"]
        for c in ("smdo-dsc", "dsc", "pd")
    }
    # The plant's velocity loop has an autopilot's integral term (sim/plant.py): it rejects
    # the wind's steady drag for the baselines too, so the observer's lead is the gust and
    # actuator-lag part (it was 3x and more against a plant without the term).
    assert rms["smdo-dsc"] < 0.05
    assert rms["smdo-dsc"] * 1.5 < rms["dsc"]
    assert rms["smdo-dsc"] < rms["pd"]


def test_disconnected_topology_is_rejected() -> None:
    doc = hover_show()
    doc["topology"] = {"kind": "edges", "edges": [[0, 1, 1.0], [1, 2, 1.0], [3, 4, 1.0]]}
    show = parse_show(doc)
    cs = compile_show(show)
    assert isinstance(show.topology, EdgesTopology)
    with pytest.raises(TopologyError, match=r"slots 3, 4 are not reachable"):
        build_graph(show.topology, cs.homes, cs.leader(0.0).pos)


def test_same_seed_same_numbers() -> None:
    show = parse_show(hover_show())
    cfg = RehearsalConfig(wind="steady=3@90,rand=0.5", seed=7)
    a, b = rehearse(show, cfg).report.to_json(), rehearse(show, cfg).report.to_json()
    for k in ("tracking_error_m", "formation_error_m", "min_separation_m"):
        assert a[k] == b[k]
    c = rehearse(show, RehearsalConfig(wind="steady=3@90,rand=0.5", seed=8)).report.to_json()
    assert c["tracking_error_m"] != a["tracking_error_m"]
