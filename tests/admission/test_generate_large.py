"""sim.generate: unchanged output up to 200 drones; the large-N matching is fast and sound."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pytest

from sim.generate import _ground_grid, _match, _word, generate

ROOT = Path(__file__).resolve().parents[2]

# sha256 (first 16 hex) of json.dumps(generate(kind, n), sort_keys=True) before the large-N path
DIGESTS = {
    ("grid", 200): "f4d3f4b9a9cde32a",
    ("sphere", 150): "7633b46d5b5851cc",
    ("ring", 200): "e967d49185d49240",
    ("demo", 60): "d89aeaf102f246be",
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


def test_large_matching_is_fast_and_a_permutation() -> None:
    n = 5000
    grid = _ground_grid(n, 2.5)
    word = _word("SKY", n, 2.5)
    t0 = time.perf_counter()
    out = _match(grid, word)
    assert time.perf_counter() - t0 < 20.0  # the exact assignment takes minutes here
    # every target used once
    key = lambda p: np.lexsort(p.T[::-1])  # noqa: E731
    assert np.array_equal(out[key(out)], word[key(word)])
    # close to optimal: within a few % of the sorted-by-'right' assignment (optimal here)
    cost = float(((grid - out) ** 2).sum())
    ideal = word[np.argsort(word[:, 1], kind="stable")][np.argsort(np.argsort(grid[:, 1]))]
    assert cost <= 1.05 * float(((grid - ideal) ** 2).sum())
