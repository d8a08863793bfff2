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
