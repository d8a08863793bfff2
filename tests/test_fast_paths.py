"""The rehearsal's fast paths give the answers of the plain computations they replace."""

from __future__ import annotations

import numpy as np

from sim.downwash import DownwashModel
from sim.metrics import SeparationTracker, min_separation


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


def test_multirotor_step_is_rk4() -> None:
    """The closed-form step equals the literal RK4 of the velocity loop (air and ground)."""
    from sim.plant import MultirotorPlant

    rng = np.random.default_rng(7)
    n = 50
    pos0 = np.column_stack((rng.normal(0, 5, (n, 2)), rng.uniform(0.0, 3.0, n)))
    pos0[:10, 2] = 0.0  # some on the ground
    plant = MultirotorPlant(pos0, tau_scale=rng.uniform(0.7, 1.3, n))
    ref = MultirotorPlant(pos0, tau_scale=plant.tau_scale)
    prm = ref.params
    for _ in range(100):
        sp = rng.normal(0.0, 3.0, (n, 3))
        sp[:5, 2] = -1.0  # these stay down
        wind = rng.normal(0.0, 4.0, (n, 3))
        plant.step_velocity(0.02, sp, wind, 2)
        h = 0.01
        for _ in range(2):  # the literal RK4, as the plant was written before
            err = (sp - ref.vel) * ref._inv_tau
            axy = np.hypot(err[:, 0], err[:, 1])
            k = np.minimum(1.0, prm.accel_max_xy / np.maximum(axy, 1e-12))
            a = err.copy()
            a[:, 0] *= k
            a[:, 1] *= k
            a[:, 2] = np.clip(err[:, 2], -prm.accel_max_z, prm.accel_max_z)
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
    assert plant.on_ground.any()
