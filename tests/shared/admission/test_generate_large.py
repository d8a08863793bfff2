"""shared.show.generate: pinned output for the example sizes, every kind admitted by the admission
engine at the sizes an operator tries, and the large-N matching fast and sound."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

import shared.show.shapes as generate_mod
from shared.admission import admit
from shared.show import parse_show
from shared.show.evaluate import compile_show
from shared.show.generate import KINDS, generate
from shared.show.shapes import SLAB as _SLAB
from shared.show.shapes import ground_grid as _ground_grid
from shared.show.shapes import match as _match
from shared.show.shapes import morph_clearance as _morph_clearance
from shared.show.shapes import word as _word

ROOT = Path(__file__).resolve().parents[3]

# sha256 (first 16 hex) of json.dumps(generate(kind, n), sort_keys=True). Re-pinned on
# 2026-12-17 when these shows were made admissible: grid's way home is matched (its
# unmatched return crossed paths), the sphere lands on the home set seen from its final
# heading (it ended 2.5 m off), the ring declares the envelope it flies in (its top was
# at 207 m under a 120 m limit), the demo beyond 20 drones is a target and nested chevrons.
DIGESTS = {
    ("grid", 200): "46605026bc2ba488",
    ("sphere", 150): "522bd208210dc220",
    ("ring", 200): "6d274e6815b4a99c",
    ("demo", 60): "49bbc429d8f30c05",
}


@pytest.mark.parametrize(
    ("name", "kind", "n"),
    [("default.json", "demo", 10), ("ring.json", "ring", 24), ("grid-100.json", "grid", 100)],
)
def test_example_shows_are_what_generate_writes(name: str, kind: str, n: int) -> None:
    on_disk = json.loads((ROOT / "shows" / name).read_text())
    assert json.loads(json.dumps(generate(kind, n))) == on_disk


@pytest.mark.parametrize(("kind", "n"), sorted(DIGESTS))
def test_small_shows_unchanged(kind: str, n: int) -> None:
    text = json.dumps(generate(kind, n), sort_keys=True).encode()
    assert hashlib.sha256(text).hexdigest()[:16] == DIGESTS[(kind, n)]


def test_large_matching_is_slabbed_and_a_permutation(monkeypatch: pytest.MonkeyPatch) -> None:
    n = 5000
    grid = _ground_grid(n, 2.5)
    word = _word("SKY", n, 2.5)
    sizes: list[int] = []

    def recording(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sizes.append(cost.shape[0])
        return linear_sum_assignment(cost)

    monkeypatch.setattr(generate_mod, "linear_sum_assignment", recording)
    out = _match(grid, word)
    # slab by slab: the exact 5000 x 5000 assignment takes minutes
    assert sum(sizes) == n
    assert max(sizes) <= 2 * _SLAB
    # every target used once
    key = lambda p: np.lexsort(p.T[::-1])  # noqa: E731
    assert np.array_equal(out[key(out)], word[key(word)])
    # close to optimal: within a few % of the sorted-by-'right' assignment (optimal here)
    cost = float(((grid - out) ** 2).sum())
    ideal = word[np.argsort(word[:, 1], kind="stable")][np.argsort(np.argsort(grid[:, 1]))]
    assert cost <= 1.05 * float(((grid - ideal) ** 2).sum())


@pytest.mark.parametrize("n", [40, 150, 1000])
@pytest.mark.parametrize("kind", KINDS)
def test_generated_shows_pass_admission(kind: str, n: int) -> None:
    rep = admit(parse_show(generate(kind, n)))
    assert rep.admitted, [f"{f.rule}: {f.message}" for f in rep.errors]


@pytest.mark.parametrize("n", [4, 7, 8, 10, 11, 12, 16, 20])
def test_line_demo_sizes_pass_admission(n: int) -> None:
    """The one-line demo up to 20 drones: at 4, 7, 8 and from 12 its unmatched way home
    crossed paths (two of 4 drones 1 cm apart)."""
    rep = admit(parse_show(generate("demo", n)))
    assert rep.admitted, [f"{f.rule}: {f.message}" for f in rep.errors]


def test_morph_clearance_is_the_sampled_minimum() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(9, 3)) * 4, rng.normal(size=(9, 3)) * 4
    s = np.linspace(0.0, 1.0, 20001)[:, None, None]
    path = (1 - s) * a + s * b  # (S, N, 3)
    d = np.linalg.norm(path[:, :, None] - path[:, None, :], axis=-1)
    d[:, np.arange(9), np.arange(9)] = np.inf
    assert _morph_clearance(a, b) == pytest.approx(float(d.min()), abs=1e-3)
    assert _morph_clearance(a, a) == pytest.approx(float(d[0].min()))


@pytest.mark.parametrize("n", [4, 10, 12])
def test_line_demo_keeps_a_flying_margin_over_its_separation(n: int) -> None:
    """The demo's slots are assigned for clearance, not travel alone: the example show's
    squared-distance matching passed two drones 1.03 m apart under its 1.0 m limit, which
    RTK-grade fixes alone (2 cm wander per drone) break in flight."""
    show = parse_show(generate("demo", n))
    cs = compile_show(show)
    ts = np.arange(0.0, cs.duration, 0.05)
    pos = cs.sample(ts).pos
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    d[:, np.arange(n), np.arange(n)] = np.inf
    assert float(d.min()) >= 1.3 * show.limits.min_separation
