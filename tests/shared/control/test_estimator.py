"""The position estimator: velocity propagation, latency-compensated fusion of fixes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.control.estimator import Estimator, EstimatorParams, steady_state_gain

DT = 0.02  # s, 50 Hz loop
SIGMA = np.array([0.016, 0.016, 0.025])  # m, white σ of a fix (rtk-10hz)
VEL_SIGMA = 0.02  # m/s


def _params(**kw: float) -> EstimatorParams:
    base: dict[str, object] = {
        "dt": DT,
        "fix_period": 0.1,
        "fix_sigma": tuple(float(s) for s in SIGMA),
        "vel_sigma": (VEL_SIGMA,) * 3,
        "max_latency_s": 0.2,
    }
    base.update(kw)
    return EstimatorParams(**base)  # type: ignore[arg-type]


def _truth(t: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A known trajectory per drone (m, m/s): a circle of 10 m at 2 m/s, a climb, and a
    per-drone phase, so that every drone's path differs."""
    k = np.arange(n)[:, None]
    w = 0.2
    ph = 0.3 * k[:, 0]
    pos = np.stack([10 * np.cos(w * t + ph), 10 * np.sin(w * t + ph), 5 + 0.5 * t + 0 * ph], axis=1)
    vel = np.stack(
        [-10 * w * np.sin(w * t + ph), 10 * w * np.cos(w * t + ph), 0.5 + 0 * ph], axis=1
    )
    return pos, vel


def _delivered(fixes: list[tuple[float, np.ndarray]], t: float) -> tuple[float, np.ndarray]:
    """The latest fix sampled at or before ``t`` (the first one before that)."""
    for f in reversed(fixes):
        if f[0] <= t + 1e-9:
            return f
    return fixes[0]


def _run(
    n: int,
    truth: object,
    seconds: float = 40.0,
    latency_steps: int = 4,
    fix_every: int = 5,
    seed: int = 1,
    params: EstimatorParams | None = None,
) -> tuple[np.ndarray, np.ndarray, Estimator]:
    """Fly the estimator along ``truth(t, n)`` with 10 Hz fixes 80 ms late and noisy
    velocity at 50 Hz; the random draws are per drone (one generator per drone), so a
    drone's inputs are the same whatever N. Returns the per-step estimate error (T, N, 3)
    after 5 s, the error of the raw fixes held as a controller would see them, and the
    estimator."""
    assert callable(truth)
    rngs = [np.random.default_rng([seed, i]) for i in range(n)]

    def draw(scale: np.ndarray | float) -> np.ndarray:
        return np.stack([r.normal(0.0, 1.0, 3) for r in rngs]) * scale

    est = Estimator(n, params or _params())
    p0, v0 = truth(0.0, n)
    est.reset(p0, v0, 0.0)
    fixes: list[tuple[float, np.ndarray]] = [(0.0, p0)]
    errs, raw = [], []
    for k in range(1, int(seconds / DT)):
        t = k * DT
        p, v = truth(t, n)
        est.propagate(v + draw(VEL_SIGMA), t)
        if k % fix_every == 0:
            fixes.append((t, p + draw(SIGMA)))
        # the latest fix sampled at least latency_steps ago: held, delivered late
        t_fix, fix = _delivered(fixes, t - latency_steps * DT)
        est.fuse(fix, t_fix)
        if t > 5.0:
            errs.append(est.estimate[0] - p)
            raw.append(fix - p)
    return np.array(errs), np.array(raw), est


def test_a_delayed_10hz_fix_is_filtered_well_below_its_own_error() -> None:
    errs, raw, _ = _run(20, _truth)
    rms = math.sqrt(float((errs**2).sum(axis=2).mean()))
    raw_rms = math.sqrt(float((raw**2).sum(axis=2).mean()))
    floor = float(np.linalg.norm(SIGMA))  # 3.4 cm: the white error of one fix
    print(f"estimate {rms * 100:.2f} cm, held delayed fix {raw_rms * 100:.2f} cm")
    assert rms < 0.4 * floor  # filtered: 0.8 cm measured
    assert raw_rms > floor  # the raw fix also lags speed × (latency + hold)


def test_no_lag_bias_on_a_constant_velocity_track() -> None:
    v = np.array([4.0, -3.0, 1.5])  # m/s: 80 ms of uncompensated latency is 41 cm

    def line(t: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        return np.tile(v * t, (n, 1)), np.tile(v, (n, 1))

    errs, _, _ = _run(20, line)
    mean = errs.mean(axis=(0, 1))  # m, per axis
    print("mean error per axis (mm)", mean * 1000)
    assert np.all(np.abs(mean) < 0.002)


def test_n1_and_n100_give_the_same_per_drone_results() -> None:
    many, _, _ = _run(100, _truth, seconds=10.0)
    for i in (0, 37, 99):

        def one(t: float, n: int, i: int = i) -> tuple[np.ndarray, np.ndarray]:
            p, v = _truth(t, 100)
            return p[i : i + 1], v[i : i + 1]

        # drone i alone, with drone i's own random stream: bit for bit the same
        np.testing.assert_array_equal(_run_single(one, i), many[:, i : i + 1])


def _run_single(truth: object, i: int) -> np.ndarray:
    """:func:`_run` for one drone whose random stream is drone ``i``'s of the fleet."""
    assert callable(truth)
    rng = np.random.default_rng([1, i])
    est = Estimator(1, _params())
    p0, v0 = truth(0.0, 1)
    est.reset(p0, v0, 0.0)
    fixes: list[tuple[float, np.ndarray]] = [(0.0, p0)]
    errs = []
    for k in range(1, int(10.0 / DT)):
        t = k * DT
        p, v = truth(t, 1)
        est.propagate(v + rng.normal(0.0, 1.0, (1, 3)) * VEL_SIGMA, t)
        if k % 5 == 0:
            fixes.append((t, p + rng.normal(0.0, 1.0, (1, 3)) * SIGMA))
        t_fix, fix = _delivered(fixes, t - 4 * DT)
        est.fuse(fix, t_fix)
        if t > 5.0:
            errs.append(est.estimate[0] - p)
    return np.array(errs)


def test_a_held_fix_is_fused_once() -> None:
    est = Estimator(2, _params())
    est.reset(np.zeros((2, 3)), np.zeros((2, 3)), 0.0)
    est.propagate(np.zeros((2, 3)), 0.02)
    fix = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert est.fuse(fix, 0.02).all()
    once = est.estimate[0].copy()
    est.propagate(np.zeros((2, 3)), 0.04)
    assert not est.fuse(fix, 0.02).any()  # the same sample, held: not fused again
    np.testing.assert_array_equal(est.estimate[0], once)
    assert once[0, 0] == pytest.approx(0.1 * est.k_pos[0])


def test_a_missing_fix_leaves_that_drone_alone() -> None:
    est = Estimator(2, _params())
    est.reset(np.zeros((2, 3)), np.zeros((2, 3)), 0.0)
    est.propagate(np.zeros((2, 3)), 0.02)
    fix = np.array([[0.1, 0.0, 0.0], [np.nan, np.nan, np.nan]])
    np.testing.assert_array_equal(est.fuse(fix, 0.02), [True, False])
    assert est.estimate[0][1].tolist() == [0.0, 0.0, 0.0]


def test_the_fix_is_compared_at_its_own_time() -> None:
    """Flying at 5 m/s with perfect velocity, a perfect fix 100 ms old agrees with the
    estimate then: no correction (a comparison with the estimate now would pull it back
    by 0.5 m × K)."""
    est = Estimator(1, _params(max_latency_s=0.3))
    v = np.array([[5.0, 0.0, 0.0]])
    est.reset(np.zeros((1, 3)), v, 0.0)
    for k in range(1, 21):
        est.propagate(v, k * DT)
    est.fuse(v * 0.3, 0.3)  # sampled at 0.3 s, fused at 0.4 s
    np.testing.assert_allclose(est.estimate[0], v * 0.4, atol=1e-12)
    pos, _ = est.predict(0.42)
    np.testing.assert_allclose(pos, v * 0.42, atol=1e-12)


def test_gain_from_the_noise_figures() -> None:
    """The scalar closed form and the two-state Riccati iteration agree where the bias
    state is negligible, and a noisier fix gets a smaller gain."""
    kx, kb = steady_state_gain(0.1, 0.016, VEL_SIGMA**2 * DT)
    assert kb == 0.0
    assert 0.03 < kx < 0.1
    kx2, kb2 = steady_state_gain(0.1, 0.016, VEL_SIGMA**2 * DT, bias_rate=1e-7)
    assert kx2 == pytest.approx(kx, rel=1e-3)
    assert kb2 <= 0.0  # a velocity reading too low (fix ahead) lowers the bias estimate
    assert steady_state_gain(0.1, 0.5, VEL_SIGMA**2 * DT)[0] < kx
    assert steady_state_gain(0.1, 0.0, VEL_SIGMA**2 * DT) == (1.0, 0.0)


def test_a_velocity_bias_is_estimated_and_removed() -> None:
    bias = np.array([0.05, -0.03, 0.02])  # m/s, in the velocity measurement
    v = np.array([1.0, 0.0, 0.0])

    def line(t: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        return np.tile(v * t, (n, 1)), np.tile(v + bias, (n, 1))  # measured = true + b

    errs, _, est = _run(4, line, seconds=60.0, params=_params(bias_rate=0.002))
    np.testing.assert_allclose(est.bias, np.tile(bias, (4, 1)), atol=0.01)
    assert np.abs(errs[-500:].mean(axis=(0, 1))).max() < 0.003


def test_bad_params_are_refused() -> None:
    with pytest.raises(ValueError, match="positive"):
        _params(dt=0.0)
    with pytest.raises(ValueError, match="non-negative"):
        _params(bias_rate=-1.0)


def test_update_is_reset_propagate_fuse_predict() -> None:
    a, b = Estimator(1, _params()), Estimator(1, _params())
    v = np.array([[1.0, 0.5, 0.0]])
    fix = np.array([[0.02, 0.0, 0.0]])
    a.update(v, 0.0, np.zeros((1, 3)), 0.0, 0.0)
    b.reset(np.zeros((1, 3)), v, 0.0)
    pa = a.update(v, 0.02, fix, 0.02, 0.04)
    b.propagate(v, 0.02)
    b.fuse(fix, 0.02)
    pb = b.predict(0.04)
    np.testing.assert_array_equal(pa[0], pb[0])
    np.testing.assert_array_equal(pa[1], pb[1])
