"""The show's reference as a control loop samples it (shared/show/reference.py): the
interpolating block sampler against the exact show, and the air floor's join."""

from __future__ import annotations

import numpy as np
import pytest

from shared.control.types import Reference
from shared.show.evaluate import compile_show
from shared.show.load import parse_show
from shared.show.reference import (
    AIR_FLOOR_ACCEL,
    AIR_FLOOR_BLEND_M,
    AIR_FLOOR_M,
    ReferenceBlocks,
    floor_reference,
    join_width,
)
from tests.support.shows import short_show

DT = 0.02  # s, the agent's default control period


def test_reference_blocks_match_the_exact_show_reference() -> None:
    cs = compile_show(parse_show(short_show(8.0)))
    blocks = ReferenceBlocks(cs, DT, 50)
    rng = np.random.default_rng(1)
    ts = np.concatenate([np.sort(rng.uniform(0, cs.duration, 500)), [0.0, cs.duration]])
    for t in ts.tolist():
        a, b = blocks.at(t), cs.reference(t)
        assert np.max(np.abs(a.pos - b.pos)) < 1e-3  # m
        assert np.max(np.abs(a.vel - b.vel)) < 1e-3  # m/s
        assert np.max(np.abs(a.leader_pos - b.leader_pos)) < 1e-3
        assert np.allclose(a.offset, b.offset, atol=1e-6)


def test_grid_points_are_the_show_sampled_there_and_what_ticks_interpolate() -> None:
    """The rehearsal's fixed steps (``at_step``) and the agent's ticks (``at``) draw on the
    one sampled grid: grid point k is the show sampled at k · step (held at its end), and a
    tick at that time interpolates to the same arrays."""
    cs = compile_show(parse_show(short_show(8.0)))
    steps = int(cs.duration / DT) + 20  # past the end: held there
    fleet, ticks = ReferenceBlocks(cs, DT, 37), ReferenceBlocks(cs, DT, 37)
    for k in [*range(0, steps, 7), 36, 37, 38, 74, 0]:  # block edges, and back to the start
        t = min(k * DT, cs.duration)
        sample = cs.sample(np.array([t]))
        got = fleet.at_step(k)
        np.testing.assert_array_equal(got.pos, sample.pos[0])
        np.testing.assert_array_equal(got.vel, sample.vel[0])
        np.testing.assert_array_equal(got.offset_vel, sample.offset_vel[0])
        if k * DT <= cs.duration:
            assert np.allclose(ticks.at(k * DT).pos, got.pos, atol=1e-9)


def test_block_zero_is_the_exact_reference() -> None:
    cs = compile_show(parse_show(short_show(8.0)))
    exact = ReferenceBlocks(cs, DT, 0)
    for t in (0.0, 1.234, 7.99):
        np.testing.assert_array_equal(exact.at(t).pos, cs.reference(t).pos)


@pytest.mark.parametrize("climb", [0.5, 1.0, 2.6])
def test_the_floor_joins_the_plan_with_its_climb_rate(climb: float) -> None:
    floor, blend, accel = AIR_FLOOR_M, AIR_FLOOR_BLEND_M, AIR_FLOOR_ACCEL
    t = np.linspace(0.0, 6.0 / climb, 6001)
    p = np.zeros((t.size, 3))
    p[:, 2] = zp = climb * t  # a plan climbing through the floor
    v = np.zeros((t.size, 3))
    v[:, 2] = climb
    ref = Reference(p, v, p * 0, p[0], p[0], p, p * 0)
    r = floor_reference(ref, floor, blend, accel)
    z_ref, vz_ref = r.pos[:, 2], r.vel[:, 2]
    w = float(join_width(np.array([climb]), blend, accel)[0])
    assert z_ref[zp >= floor + w] == pytest.approx(zp[zp >= floor + w])  # the plan itself
    assert z_ref[zp <= floor - w] == pytest.approx(floor)  # held at the floor
    assert np.all(z_ref >= floor - 1e-12)  # never under it
    up = zp >= floor
    assert np.all((z_ref - zp)[up] <= w / 4 + 1e-9)  # at most w/4 above the plan, at the floor
    assert np.gradient(z_ref, t) == pytest.approx(vz_ref, abs=2e-2 * climb)  # C¹, no step
    assert np.gradient(vz_ref, t).max() <= accel * 1.05  # flyable


def test_a_plan_well_above_the_floor_is_left_as_it_is() -> None:
    z = np.zeros((2, 3))
    p = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 9.0]])
    ref = Reference(p, z, z, p[0], z[0], p, z)
    assert floor_reference(ref) is ref
