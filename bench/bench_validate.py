"""Admission speed: 100 / 1 000 / 5 000 drones × 10 min, k-d tree vs naive all-pairs, and
large-show I/O (CSV export / import, native JSON with fine keyframes).

Shows are ``shared.show.generate`` grids (launch grid → SKY → FORM → land) with their time
axis scaled to 600 s (built without the generator's fit-to-limits pass, which the
scaling replaces; at 5 000 drones the morphs then exceed the speed limits, so that
show is rejected — every rule still runs over every sample).
Run: ``.venv/bin/python bench/bench_validate.py [--sizes 100,1000,5000] [--io]``.
Times are wall clock and process CPU (the CPU figure is steadier on a shared machine).
"""

from __future__ import annotations

import argparse
import io
import json
import resource
import time
import zipfile
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from shared.admission import admit, admit_bytes
from shared.admission.kinematics import iter_chunks
from shared.admission.separation import SeparationCheck, min_separation_naive
from shared.importers import export_csv
from shared.show import compile_show, parse_show
from shared.show.generate import _grid_show
from shared.show.shapes import ground_grid as _ground_grid

T = TypeVar("T")


def timed(f: Callable[[], T]) -> tuple[T, float, float]:
    """(result, wall s, CPU s)."""
    w, c = time.perf_counter(), time.process_time()
    out = f()
    return out, time.perf_counter() - w, time.process_time() - c


def ten_minutes(n: int) -> dict[str, Any]:
    """The grid show for n drones, its time axis scaled to 600 s."""
    d = _grid_show(n)
    k = 600.0 / d["duration"]
    d["duration"] = 600.0
    for part in ("leader", "formations", "lights"):
        for kf in d[part]["keyframes"]:
            kf["t"] = min(round(kf["t"] * k, 3), 600.0)
    return d


def fine_json(n: int = 1000, dur: float = 600.0) -> dict[str, Any]:
    """n drones × dur s with one formation keyframe per second (linear): a big native show."""
    grid = _ground_grid(n, 2.5)
    kfs = []
    for t in np.arange(0.0, dur + 1.0, 1.0):
        off = grid.copy()
        lift = np.clip(min(t, dur - t) / 20.0, 0.0, 1.0)
        off[:, 2] = lift * (20.0 + 5.0 * np.sin(grid[:, 0] / 10.0 + t / 30.0))
        kfs.append({"t": float(t), "offsets": np.round(off, 4).tolist()})
    return {
        "format": "skyform-show/1",
        "name": "fine keyframes",
        "drones": n,
        "duration": dur,
        "leader": {"keyframes": [{"t": 0, "pos": [0, 0, 0]}]},
        "formations": {"interp": "linear", "keyframes": kfs},
    }


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bench_admit(n: int, naive_samples: int) -> None:
    (d, t_build, _) = timed(lambda: ten_minutes(n))
    text = json.dumps(d)
    show, t_load, _ = timed(lambda: parse_show(text))
    rep, t_admit, c_admit = timed(lambda: admit(show))
    print(
        f"{n:5d} drones × 600 s: built {t_build:.1f} s, JSON {len(text) / 1e6:.1f} MB load "
        f"{t_load:.2f} s, admit {t_admit:.2f} s wall / {c_admit:.2f} s CPU "
        f"({len(rep.errors)} errors, {len(rep.warnings)} warnings)"
    )
    cs = compile_show(show)
    # the naive loop over the busiest stretch (the middle of the show, drones in the air)
    mid_t = 300.0
    chunks = [c.pos for c in iter_chunks(cs, 0.1) if abs(c.ts[0] - mid_t) < 10.0]
    pos = np.concatenate(chunks)[:naive_samples]
    ts = np.arange(len(pos)) * 0.1
    chk = SeparationCheck(show.limits.min_separation, 0.5)
    _, t_tree, _ = timed(lambda: chk.update(ts, pos))
    _, t_naive, _ = timed(lambda: min_separation_naive(pos, 0.5))
    print(
        f"      separation over {len(pos)} samples: k-d tree {t_tree * 1e3 / len(pos):.2f} ms,"
        f" naive all-pairs {t_naive * 1e3 / len(pos):.2f} ms per sample "
        f"(naive/tree = {t_naive / max(t_tree, 1e-9):.0f}×)"
    )


def bench_io() -> None:
    show = parse_show(ten_minutes(1000))
    files, t_exp, c_exp = timed(lambda: export_csv(show, "nwu", 0.1))
    size = sum(len(b) for b in files.values())
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    data = buf.getvalue()
    del files, buf
    print(
        f"CSV export 1000 drones × 600 s @ 0.1 s: {t_exp:.1f} s wall / {c_exp:.1f} s CPU, "
        f"{size / 1e6:.0f} MB text, {len(data) / 1e6:.0f} MB ZIP; peak RSS so far {rss_mb():.0f} MB"
    )
    (imp, rep), t_imp, c_imp = timed(lambda: admit_bytes(data, "show.zip"))
    assert imp is not None, rep.findings
    print(
        f"CSV ZIP import + admit: {t_imp:.1f} s wall / {c_imp:.1f} s CPU "
        f"({len(imp.formations.keyframes)} formation, "
        f"{len(imp.lights.keyframes) if imp.lights else 0} light keyframes; "
        f"{'admitted' if rep.admitted else 'rejected'}); peak RSS {rss_mb():.0f} MB"
    )
    text = json.dumps(fine_json())
    fine, t_load, _ = timed(lambda: parse_show(text))
    rep, t_adm, _ = timed(lambda: admit(fine))
    print(
        f"native JSON 1000 drones × 600 s, 601 keyframes: {len(text) / 1e6:.1f} MB, "
        f"load (json + pydantic) {t_load:.2f} s, admit {t_adm:.2f} s; peak RSS {rss_mb():.0f} MB"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="100,1000,5000")
    ap.add_argument("--naive-samples", type=int, default=50)
    ap.add_argument("--io", action="store_true", help="also CSV export/import and big JSON")
    args = ap.parse_args()
    for n in (int(s) for s in args.sizes.split(",") if s):
        bench_admit(n, args.naive_samples)
    if args.io:
        bench_io()


if __name__ == "__main__":
    main()
