"""Admission speed: 100 / 1 000 / 5 000 drones × 10 min, and k-d tree vs naive all-pairs.

Shows are ``sim.generate`` grids with their time axis stretched to 600 s.
Run: ``.venv/bin/python bench/bench_validate.py [--sizes 100,1000,5000]``.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from shared.admission import admit
from shared.admission.kinematics import iter_chunks
from shared.admission.separation import SeparationCheck, min_separation_naive
from shared.show import compile_show, parse_show
from sim.generate import generate


def ten_minutes(n: int) -> dict[str, Any]:
    d = generate("grid", n)
    k = 600.0 / d["duration"]
    d["duration"] = 600.0
    for part in ("leader", "formations", "lights"):
        for kf in d[part]["keyframes"]:
            kf["t"] = min(round(kf["t"] * k, 3), 600.0)
    return d


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="100,1000,5000")
    ap.add_argument("--naive-samples", type=int, default=50)
    args = ap.parse_args()
    for n in (int(s) for s in args.sizes.split(",")):
        d = ten_minutes(n)
        text = json.dumps(d)
        t0 = time.perf_counter()
        show = parse_show(text)
        t_load = time.perf_counter() - t0
        t0 = time.perf_counter()
        rep = admit(show)
        t_admit = time.perf_counter() - t0
        print(
            f"{n:5d} drones × 600 s: JSON {len(text) / 1e6:.1f} MB load {t_load:.2f} s, "
            f"admit {t_admit:.2f} s ({len(rep.errors)} errors, {len(rep.warnings)} warnings)"
        )
        cs = compile_show(show)
        chunks = [c.pos for c in iter_chunks(cs, 0.1)]
        pos = np.concatenate(chunks)
        mid = pos[len(pos) // 2 - args.naive_samples // 2 :][: args.naive_samples]
        ts = np.arange(len(mid)) * 0.1
        vmax = float(np.abs(np.diff(mid, axis=0)).max() / 0.1 * np.sqrt(3))
        t0 = time.perf_counter()
        SeparationCheck(show.limits.min_separation, 0.5).update(ts, mid, vmax)
        t_tree = time.perf_counter() - t0
        t0 = time.perf_counter()
        min_separation_naive(mid, 0.5)
        t_naive = time.perf_counter() - t0
        print(
            f"      separation over {len(mid)} samples: k-d tree {t_tree * 1e3 / len(mid):.2f} ms,"
            f" naive all-pairs {t_naive * 1e3 / len(mid):.2f} ms per sample "
            f"(naive/tree = {t_naive / max(t_tree, 1e-9):.0f}×)"
        )


if __name__ == "__main__":
    main()
