"""The fast rule kernels agree with straightforward reference implementations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from shared.admission.geofence import is_convex, signed_distance
from shared.admission.kinematics import ACCEL_WINDOW, iter_chunks, keyframe_times
from shared.admission.separation import SeparationCheck, min_separation_naive
from shared.show import compile_show, parse_show
from shared.show.generate import generate


def _ref_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(points × edges) reference: exact distance to the nearest segment, sign from matplotlib."""
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    u = np.clip(((p[:, None, :] - a) * e).sum(-1) / (e * e).sum(-1), 0.0, 1.0)
    dist = np.linalg.norm(p[:, None, :] - (a + u[..., None] * e), axis=-1).min(axis=1)
    inside = MplPath(poly).contains_points(p)
    return np.where(inside, dist, -dist)


def _star(rng: np.random.Generator, k: int) -> np.ndarray:
    ang = np.sort(rng.uniform(0, 2 * math.pi, k))
    r = rng.uniform(20, 100, k)
    return np.column_stack((r * np.cos(ang), r * np.sin(ang)))


@pytest.mark.parametrize("seed", range(6))
def test_geofence_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-120, 120, (4000, 2))
    star = _star(rng, 9)
    assert not is_convex(star)
    ref = _ref_distance(pts, star)
    got = signed_distance(pts.reshape(40, 100, 2), star).ravel()
    far = np.abs(ref) > 1e-6  # matplotlib's edge convention is its own
    assert np.allclose(got[far], ref[far], atol=1e-9)
    # convex: inside it is the exact distance, outside a lower bound (closer to 0)
    ang = np.linspace(0, 2 * math.pi, 7, endpoint=False) + seed
    hexa = np.column_stack((80 * np.cos(ang), 60 * np.sin(ang)))
    if seed % 2:
        hexa = hexa[::-1]  # either winding
    assert is_convex(hexa)
    ref = _ref_distance(pts, hexa)
    got = signed_distance(pts, hexa)
    inside = ref > 1e-9
    assert np.allclose(got[inside], ref[inside], atol=1e-9)
    assert np.all(got[ref < -1e-9] < 0)
    assert np.all(got[ref < -1e-9] >= ref[ref < -1e-9] - 1e-9)


def _naive_close(pos: np.ndarray, lim: float, ground: float) -> tuple[int, float]:
    """All pairs, every step: the closest approach with straight moves between samples."""
    count, best = 0, math.inf
    up_all = pos[..., 2] >= ground
    iu = np.triu_indices(pos.shape[1], 1)
    for k, p in enumerate(pos):
        rel = p[:, None] - p[None]
        up = up_all[k][:, None] | up_all[k][None, :]
        if k + 1 < len(pos):
            q = pos[k + 1]
            dr = q[:, None] - q[None] - rel
            f = np.clip(-(rel * dr).sum(-1) / np.maximum((dr * dr).sum(-1), 1e-300), 0, 1)
            rel = rel + f[..., None] * dr
            up |= up_all[k + 1][:, None] | up_all[k + 1][None, :]
        d = np.linalg.norm(rel, axis=-1)
        d[~up] = np.inf  # both on the ground: no conflict
        dd = d[iu]
        count += int((dd < lim).sum())
        best = min(best, float(dd.min()))
    return count, best


@pytest.mark.parametrize("seed", range(4))
def test_separation_matches_all_pairs(seed: int) -> None:
    """Random fast-moving clouds (some drones on the ground): same close pair-samples as O(N²)."""
    rng = np.random.default_rng(seed)
    n, k = 150, 47
    p0 = rng.uniform([-15, -15, -2], [15, 15, 12], (n, 3))
    vel = rng.normal(0, 4.0, (n, 3))
    ts = np.arange(k) * 0.1
    pos = p0 + ts[:, None, None] * vel + 0.3 * np.sin(3 * ts)[:, None, None]
    chk = SeparationCheck(min_sep=1.5, ground_height=0.5)
    half = k // 2  # in two calls, as the admission's chunks come: the edge loses nothing
    chk.update(ts[:half], pos[:half])
    chk.update(ts[half:], pos[half:])
    chk.finding()
    count, best = _naive_close(pos, 1.5, 0.5)
    assert count > 0
    assert chk.count == count
    assert math.isclose(chk.min_seen, best, rel_tol=1e-9)
    assert math.isclose(min_separation_naive(pos, 0.5), best, rel_tol=1e-9)


def test_a_crossing_between_samples_is_caught() -> None:
    """Two drones cross head-on at 16 m/s relative with a 0.3 m miss halfway between two
    0.1 s samples: at the samples they are 0.85 m apart, the closest approach is 0.3 m."""
    ts = np.arange(11) * 0.1
    x = (ts - 0.55) * 8.0
    pos = np.zeros((len(ts), 2, 3))
    pos[:, 0, 0], pos[:, 1, 0] = x, -x
    pos[:, 0, 1], pos[:, 1, 1] = 0.15, -0.15
    pos[..., 2] = 10.0
    chk = SeparationCheck(min_sep=1.0, ground_height=0.5)
    chk.update(ts, pos)
    f = chk.finding()
    assert f is not None
    assert f.value == pytest.approx(0.3, abs=1e-6)
    assert f.t == pytest.approx(0.55, abs=1e-6)


def test_chunked_sampling_matches_one_pass() -> None:
    """Chunk edges (and the mean-acceleration window across them) change nothing."""
    cs = compile_show(parse_show(generate("demo", 12)))
    chunks = list(iter_chunks(cs, 0.1))
    ts = np.concatenate([c.ts for c in chunks])
    assert len(chunks) > 2
    assert np.all(np.diff(ts) > 0)
    assert ts[-1] == cs.duration
    s = cs.sample(ts)
    assert np.array_equal(np.concatenate([c.pos for c in chunks]), s.pos)
    assert np.array_equal(np.concatenate([c.vel for c in chunks]), s.vel)
    m = max(1, round(ACCEL_WINDOW / 2 / 0.1))
    i = np.arange(len(ts))
    kp, km = np.minimum(i + m, len(ts) - 1), np.maximum(i - m, 0)
    cum = np.concatenate([np.zeros((1, cs.n)), np.cumsum(
        np.linalg.norm(np.diff(s.vel, axis=0), axis=-1), axis=0)])  # fmt: skip
    mean = (cum[kp] - cum[km]) / (ts[kp] - ts[km])[:, None]  # |a| averaged over the window
    want = np.maximum(np.linalg.norm(s.acc, axis=-1), mean)
    assert np.allclose(np.concatenate([c.acc for c in chunks]), want, rtol=1e-12, atol=1e-12)


def test_keyframe_samples_are_merged_in_time_order() -> None:
    """Keyframe samples join the grid in order; the grid's states and accelerations are kept."""
    cs = compile_show(parse_show(generate("demo", 12)))
    extra = keyframe_times(cs)
    grid = list(iter_chunks(cs, 0.1))
    both = list(iter_chunks(cs, 0.1, extra))
    ts = np.concatenate([c.ts for c in both])
    assert np.all(np.diff(ts) > 0)
    assert set(extra) <= set(ts)
    assert len(extra) > len(cs.show.formations.keyframes)  # min-jerk peaks inside segments
    s = cs.sample(ts)
    assert np.array_equal(np.concatenate([c.pos for c in both]), s.pos)
    assert np.array_equal(np.concatenate([c.vel for c in both]), s.vel)
    acc = np.concatenate([c.acc for c in both])
    g_ts = np.concatenate([c.ts for c in grid])
    on_grid = np.isin(ts, g_ts)
    # a grid sample's window now also takes in the keyframe samples' velocities: never less
    assert np.all(acc[on_grid] >= np.concatenate([c.acc for c in grid]) - 1e-12)
    assert np.allclose(acc[~on_grid], np.linalg.norm(s.acc[~on_grid], axis=-1), rtol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_thinning_holds_the_tolerance(seed: int) -> None:
    from shared.importers import thin_keyframes

    rng = np.random.default_rng(seed)
    ts = np.cumsum(rng.uniform(0.05, 0.15, 800))
    pos = np.cumsum(rng.normal(0, 0.05, (800, 30, 3)), axis=0)
    pos[200:400] = pos[200]  # a hold
    keep = thin_keyframes(ts, pos, 0.01)
    assert keep[0] == 0
    assert keep[-1] == len(ts) - 1
    assert len(keep) < len(ts)
    seg = np.clip(np.searchsorted(keep, np.arange(len(ts)), side="right") - 1, 0, len(keep) - 2)
    a, b = keep[seg], keep[seg + 1]
    u = ((ts - ts[a]) / (ts[b] - ts[a]))[:, None, None]
    err = np.linalg.norm(pos - (pos[a] + (pos[b] - pos[a]) * u), axis=-1)
    assert err.max() <= 0.01 + 1e-12


def test_csv_fast_and_general_line_handling_agree() -> None:
    from shared.importers.csvfmt import HEADER, parse_csv_files

    rows = [
        f"{k * 100},{k * 0.5:.4f},{-k * 0.25:.4f},{k * 0.1:.4f},{k % 256},0,255" for k in range(50)
    ]
    plain = (HEADER + "\n" + "\n".join(rows) + "\n").encode()
    messy = ("\ufeff" + HEADER + "\r\n\r\n" + "\r\n".join(rows) + "\r\n  \r\n").encode()
    a = parse_csv_files({"1.csv": plain, "2.csv": plain}, "x")
    b = parse_csv_files({"1.csv": messy, "2.csv": plain}, "x")
    assert np.array_equal(a.ts, b.ts)
    assert np.array_equal(a.pos, b.pos)
    assert a.colors is not None
    assert b.colors is not None
    assert np.array_equal(a.colors, b.colors)
