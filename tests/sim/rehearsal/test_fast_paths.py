"""The rehearsal's fast paths give the answers of the plain computations they replace."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sim.physics.downwash import DownwashModel
from sim.rehearsal.metrics import SeparationTracker, min_separation


def _fleet(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    side = int(np.ceil(np.sqrt(n)))
    p = np.column_stack(((k // side) * 2.5, (k % side) * 2.5, np.full(n, 10.0)))
    return p + rng.normal(0.0, 0.2, p.shape)


def test_separation_tracker_matches_the_full_computation() -> None:
    rng = np.random.default_rng(1)
    pos = _fleet(400, 2)
    vel = rng.normal(0.0, 0.5, pos.shape)
    sep = SeparationTracker(margin=1.0)
    for k in range(300):
        pos = pos + 0.02 * vel + np.array([0.0, 0.0, 0.05])  # drift and a common climb
        if k % 50 == 0:
            vel = rng.normal(0.0, 0.5, pos.shape)
        mask = pos[:, 2] > 10.0 + 0.1 * np.sin(np.arange(400) + k * 0.01)
        assert sep.min_separation(pos, mask) == min_separation(pos, mask)
    assert sep.full < 100  # most answers came from the candidate pairs
    # exact ties (a perfect grid) fall back to the full computation's tie-break
    grid = _fleet(100, 3)
    grid[:] = np.round(grid / 2.5) * 2.5
    t = SeparationTracker()
    for _ in range(3):
        assert t.min_separation(grid, None) == min_separation(grid, None)


def test_downwash_candidates_are_refreshed_by_relative_motion() -> None:
    rng = np.random.default_rng(4)
    pos = _fleet(200, 5)
    pos[::7, 2] += rng.uniform(0.5, 6.0, pos[::7].shape[0])  # some drones above others
    vel = rng.normal(0.0, 1.0, pos.shape)
    fast, fresh = DownwashModel(), DownwashModel()
    for k in range(200):
        pos = pos + 0.02 * vel
        air = pos[:, 2] > 0.5
        fresh._pos_ref = None  # a new candidate set every step: the plain computation
        np.testing.assert_allclose(
            fast.velocity(0.02 * k, pos, air), fresh.velocity(0.02 * k, pos, air), atol=1e-12
        )
    assert fast.refreshes < 60
    # a rigid translation of the whole fleet needs no refresh
    n0 = fast.refreshes
    for k in range(50):
        fast.velocity(4.0 + 0.02 * k, pos + np.array([3.0, -2.0, 5.0]) * k * 0.1, None)
    assert fast.refreshes == n0


@pytest.mark.parametrize("integral_time", [math.inf, 2.0])
def test_multirotor_step_is_rk4(integral_time: float) -> None:
    """The closed-form step equals the literal RK4 of the velocity loop (air and ground),
    with the velocity PI's integral term off and on (Euler per substep, anti-windup)."""
    from sim.physics.plant import MultirotorParams, MultirotorPlant

    rng = np.random.default_rng(7)
    n = 50
    pos0 = np.column_stack((rng.normal(0, 5, (n, 2)), rng.uniform(0.0, 3.0, n)))
    pos0[:10, 2] = 0.0  # some on the ground
    prm = MultirotorParams(integral_time=integral_time)
    plant = MultirotorPlant(pos0, prm, tau_scale=rng.uniform(0.7, 1.3, n))
    ref = MultirotorPlant(pos0, prm, tau_scale=plant.tau_scale)
    saturated = 0
    for _ in range(100):
        sp = rng.normal(0.0, 3.0, (n, 3))
        sp[:5, 2] = -1.0  # these stay down
        wind = rng.normal(0.0, 4.0, (n, 3))
        plant.step_velocity(0.02, sp, wind, 2)
        h = 0.01
        for _ in range(2):  # the literal RK4, as the plant was written before
            err = (sp - ref.vel) * ref._inv_tau
            u = err + ref.integ
            axy = np.hypot(u[:, 0], u[:, 1])
            k = np.minimum(1.0, prm.accel_max_xy / np.maximum(axy, 1e-12))
            a = u.copy()
            a[:, 0] *= k
            a[:, 1] *= k
            a[:, 2] = np.clip(u[:, 2], -prm.accel_max_z, prm.accel_max_z)
            if math.isfinite(integral_time):
                sat = (k < 1.0) | (np.abs(u[:, 2]) > prm.accel_max_z)
                saturated += int(sat.sum())
                ref.integ = ref.integ + np.where(sat[:, None], 0.0, h / integral_time * err)
            air = np.where(ref._ground[:, None], 0.0, 1.0)

            def f(
                v: np.ndarray, a: np.ndarray = a, air: np.ndarray = air, wind: np.ndarray = wind
            ) -> np.ndarray:
                return a + air * prm.drag * (wind - v)

            v0 = ref.vel
            k1 = f(v0)
            k2 = f(v0 + 0.5 * h * k1)
            k3 = f(v0 + 0.5 * h * k2)
            k4 = f(v0 + h * k3)
            ref.pos = ref.pos + h * (v0 + (h / 6.0) * (k1 + k2 + k3))
            ref.vel = v0 + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            ref._contact(sp)
        np.testing.assert_allclose(plant.pos, ref.pos, rtol=0, atol=1e-11)
        np.testing.assert_allclose(plant.vel, ref.vel, rtol=0, atol=1e-11)
        np.testing.assert_array_equal(plant.on_ground, ref.on_ground)
        np.testing.assert_allclose(plant.integ, ref.integ, rtol=0, atol=1e-11)
    assert plant.on_ground.any()
    assert saturated > 0 or not math.isfinite(integral_time)  # anti-windup exercised


def _to_command_polar(
    vel_c: np.ndarray,
    chi_prev: np.ndarray,
    dt: float,
    lim: Any,
    hover: float,
    speed_xy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The plain computation to_command replaced: polar round trip of every drone."""
    from shared.frames import polar_from_velocity, velocity_from_polar, wrap_angle

    v, gamma, chi = polar_from_velocity(vel_c, chi_hold=chi_prev, min_xy=1e-3)
    vxy = v * np.cos(gamma)
    max_step = np.where(speed_xy > hover, lim.max_accel * dt / np.maximum(speed_xy, 1e-9), np.inf)
    want = wrap_angle(chi - chi_prev)
    dchi = np.clip(want, -max_step, max_step)
    chi_lim = wrap_angle(chi_prev + dchi)
    vxy_c = vxy * np.maximum(np.cos(want - dchi), 0.0)
    vz = v * np.sin(gamma)
    speed, gamma_c = np.hypot(vxy_c, vz), np.arctan2(vz, vxy_c)
    return velocity_from_polar(speed, gamma_c, chi_lim), chi_lim


def test_to_command_matches_the_polar_round_trip() -> None:
    from shared.control.gains import CommandLimits
    from shared.control.saturation import to_command

    rng = np.random.default_rng(3)
    lim = CommandLimits(max_accel=2.0)
    n = 400
    for k in range(20):
        vel_c = rng.normal(0.0, 2.0, (n, 3))
        vel_c[: n // 10, :2] *= 1e-4  # some too slow to define a course: held
        chi_prev = rng.uniform(-np.pi, np.pi, n)
        speed_xy = rng.uniform(0.0, 4.0, n)
        cmd = to_command(vel_c, chi_prev, 0.02 * (k + 1), lim, 0.3, speed_xy)
        want_v, want_chi = _to_command_polar(vel_c, chi_prev, 0.02 * (k + 1), lim, 0.3, speed_xy)
        np.testing.assert_allclose(cmd.velocity(), want_v, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.cos(cmd.chi - want_chi), 1.0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cmd.speed, np.linalg.norm(want_v, axis=1), atol=1e-12)


def test_track_lags_equal_the_rotation_form() -> None:
    """apply(c) = T·diag(τ_v, τ_χ, τ_γ)·Tᵀ·c with T the (forward, right, up) axes."""
    from dataclasses import replace

    from shared.control.dsc import _TrackLags
    from shared.control.gains import Gains

    rng = np.random.default_rng(5)
    n = 300
    vel = np.asfortranarray(rng.normal(0.0, 1.0, (n, 3)))
    vel[:20] *= 1e-5  # near hover: isotropic
    vel[20:30, :2] = 0.0  # straight up or down: north by convention
    c = rng.normal(0.0, 1.0, (n, 3))
    for g in (Gains(), replace(Gains(), tau_chi=0.25)):
        lags = _TrackLags.of(vel, g)
        t = np.stack((lags.fwd, lags.right, lags.up), axis=2)  # columns f, r, u
        speed = np.linalg.norm(vel, axis=1)
        blend = np.clip(speed / g.hover_speed, 0.0, 1.0)
        taus = np.column_stack(
            (
                np.full(n, g.tau_v),
                g.tau_v + blend * (g.tau_chi - g.tau_v),
                g.tau_v + blend * (g.tau_gamma - g.tau_v),
            )
        )
        for inverse in (False, True):
            d = 1.0 / taus if inverse else taus
            want = np.einsum("nij,nj,nkj,nk->ni", t, d, t, c)
            np.testing.assert_allclose(lags.apply(c, inverse=inverse), want, atol=1e-12)


def test_fleet_and_gathered_neighbour_sums_agree() -> None:
    """The rehearsal's sparse consensus term is the agent's per-drone gathered one."""
    from shared.control.types import FleetState, Reference
    from shared.topology import graph_from_edges

    rng = np.random.default_rng(6)
    n = 60
    edges = [(0, 1, 1.0), (0, 7, 0.5)] + [
        (i, j, 1.0) for i in range(1, n) for j in (i + 1, i + 5) if j <= n
    ]
    g = graph_from_edges(n, edges)
    pos, vel = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    rp, rv = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    z = np.zeros((n, 3))
    ref = Reference(rp, rv, z, np.zeros(3), np.zeros(3), z, z)
    fleet = g.fleet_inputs(pos, vel, rp, rv).consensus_term(2.5)
    gathered = g.inputs(FleetState(pos, vel), ref).consensus_term(2.5)
    np.testing.assert_allclose(fleet, gathered, rtol=0, atol=1e-12)


def test_turbulence_lattice_run_is_the_banks_stepped() -> None:
    """The blocked, fused lattice run equals stepping each filter bank one step at a time."""
    import copy

    from sim.physics.turbulence import LEVELS_W20, DrydenField

    def make(seed: int) -> DrydenField:
        box = ((0.0, 0.0), (30.0, 30.0))
        east = np.array([0.0, 1.0, 0.0])
        rng = np.random.default_rng(seed)
        return DrydenField(LEVELS_W20["moderate"], 6.0, east, rng, bounds=box, top=40.0)

    field = make(8)
    field.velocity(0.0, np.zeros((2, 3)))  # builds the lattice
    banks = copy.deepcopy(field._banks)
    rng = copy.deepcopy(field.rng)
    rows = field._run(5)
    for r in range(5):
        for b in banks:
            b.step(rng)
        np.testing.assert_allclose(rows[r], np.stack([b.out() for b in banks]), atol=1e-12)
    # lattice steps are exact; in between a fixed drone's value moves linearly
    pos = np.array([[7.0, 9.0, 12.0]])
    f2 = make(9)
    vals = np.array([f2.velocity(0.02 * k, pos)[0] for k in range(11)])
    np.testing.assert_allclose(
        vals[1:5] - vals[0], np.outer(np.arange(1, 5) / 5, vals[5] - vals[0]), atol=1e-12
    )
    np.testing.assert_allclose(
        vals[6:10] - vals[5], np.outer(np.arange(1, 5) / 5, vals[10] - vals[5]), atol=1e-12
    )


def _sweep_naive(p0: np.ndarray, p1: np.ndarray, air: np.ndarray) -> float:
    """All pairs with a drone in the air, closest approach on the straight segments."""
    from sim.rehearsal.metrics import sweep_distances

    a, b = np.triu_indices(p0.shape[0], 1)
    keep = air[a] | air[b]
    d, _ = sweep_distances(p0, p1, a[keep], b[keep])
    return float(d.min()) if d.size else float("inf")


def test_separation_sweep_sees_pairs_close_only_between_the_samples() -> None:
    from sim.rehearsal.metrics import sweep_separation

    rng = np.random.default_rng(3)
    pos = _fleet(300, 4)
    pos[:40, 2] = 0.0  # some parked on the ground, 2.5 m apart
    vel = rng.normal(0.0, 0.5, pos.shape)
    vel[:40] = 0.0
    sep = SeparationTracker(margin=1.0)
    seen_between = 0
    for k in range(150):
        prev = pos.copy()
        pos = pos + 0.2 * vel + np.array([0.0, 0.0, 0.02])
        pos[:40, 2] = 0.0
        if k == 60:  # two drones swap places head-on, 0.2 m apart sideways
            pos[100], pos[101] = prev[101] + [0.2, 0, 0], prev[100] - [0.2, 0, 0]
        if k == 90:  # one drone passes 0.3 m over a parked one, far from it at both ends
            pos[150] = 2.0 * (prev[5] + [0.0, 0.0, 0.3]) - prev[150]
            assert np.linalg.norm(prev[150] - prev[5]) > 2.0
            assert np.linalg.norm(pos[150] - pos[5]) > 2.0
        air = pos[:, 2] > 0.5
        both = air | (prev[:, 2] > 0.5)
        d, i, j, _s = sep.sweep(pos, air)
        ref = _sweep_naive(prev, pos, both) if k else _sweep_naive(pos, pos, air)
        assert d == pytest.approx(ref, abs=1e-9)
        full = sweep_separation(prev, pos, both) if k else sweep_separation(pos, pos, air)
        assert d == pytest.approx(full[0], abs=1e-9)
        p_close = min(np.linalg.norm(prev[i] - prev[j]), np.linalg.norm(pos[i] - pos[j]))
        if d < 0.5 * p_close:
            seen_between += 1
        if k == 60:
            assert d < 0.45
        if k == 90:
            assert d < 0.35
            assert {i, j} == {5, 150}
    assert seen_between >= 1
    assert sep.full < 120  # most answers came from the candidate pairs


def _outside_plain(xy: np.ndarray, fence: np.ndarray) -> int:
    """Points outside ``fence`` by the even-odd rule, one point and one edge at a time."""
    out = 0
    for x, y in xy:
        inside = False
        for k in range(len(fence)):
            (x1, y1), (x2, y2) = fence[k], fence[(k + 1) % len(fence)]
            if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
                inside = not inside
        out += not inside
    return out


@pytest.mark.parametrize(
    "fence",
    [
        [[-20.0, -20.0], [20.0, -20.0], [20.0, 20.0], [-20.0, 20.0]],  # convex
        [[-20.0, -20.0], [20.0, -20.0], [0.0, 0.0], [20.0, 20.0], [-20.0, 20.0]],  # a notch
    ],
)
def test_fence_breaches_match_the_plain_crossing_rule(fence: list[list[float]]) -> None:
    from shared.admission.geofence import is_convex
    from sim.rehearsal.metrics import outside_fence

    poly = np.asarray(fence)
    xy = np.random.default_rng(4).uniform(-30.0, 30.0, (2000, 2))
    expected = _outside_plain(xy, poly)
    assert 0 < expected < len(xy)
    assert outside_fence(xy, poly) == expected
    assert outside_fence(xy, poly, is_convex(poly)) == expected
