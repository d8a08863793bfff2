"""Full-stack rehearsal benchmark: the largest fleet flown in real time with < 1 % missed
control deadlines, CPU per drone split into SITL / agents / GCS / broker, and the ratio
to the fast rehearsal of the same show.

    .venv/bin/python bench/bench_wire.py [--sizes 5,10,20,40] [--rate 50]

Each size flies a 16 s ring show (spacing 3 m) through the whole stack, the broker in its
own process (``mqtt="process"``) so that its CPU is measured apart from the GCS's.
Columns: missed deadlines (a tick late by ≥ one period, or skipped) over all agents'
flight ticks, the worst agent's p99 lateness, cores busy, CPU ms per drone per second
of flight split into SITL / agents / GCS / broker and their total, the wire-minus-fast
airborne tracking RMS, and ``fast×``: the wire run's wall time over the fast
rehearsal's for the same show (how much faster the fast rehearsal answers). The
machine's other load counts against the deadlines: each row carries the 1- and 5-min
load average before and after it (a 1-min load above 1 is flagged HIGH).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.show.load import parse_show
from sim.fullstack import WireConfig, run_wire


def ring_show(n: int, duration: float = 16.0) -> str:
    r = max(3.0, 3.0 * n / (2 * math.pi))
    offsets = [
        [r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n), 0.0]
        for i in range(n)
    ]
    d = duration
    fence = r + 50
    return json.dumps(
        {
            "format": "skyform-show/1",
            "name": f"bench ring {n}",
            "drones": n,
            "duration": d,
            "leader": {
                "keyframes": [
                    {"t": 0.0, "pos": [0, 0, 0]},
                    {"t": 3.0, "pos": [0, 0, 3.0]},
                    {"t": 8.0, "pos": [4, 0, 4.0]},
                    {"t": 12.0, "pos": [0, 0, 3.0]},
                    {"t": 15.0, "pos": [0, 0, 0.0]},
                    {"t": d, "pos": [0, 0, 0.0]},
                ]
            },
            "formations": {"keyframes": [{"t": 0.0, "offsets": offsets}]},
            "geofence": {
                "polygon": [[-fence, -fence], [-fence, fence], [fence, fence], [fence, -fence]]
            },
            "topology": {"kind": "knn", "k": 4, "pinned": "all"},
        }
    )


async def one(n: int, rate: float, workers: int | None) -> dict[str, Any]:
    text = ring_show(n)
    show = parse_show(text)
    cfg = WireConfig(mqtt="process", rate=rate, lead_s=6.0 + n / 20, workers=workers)
    return (await run_wire(show, text.encode(), cfg)).to_json()


def _load() -> str:
    one_min, five, _ = os.getloadavg()
    busy = " (HIGH: other jobs compete, deadlines suffer)" if one_min > 1.0 else ""
    return f"load {one_min:.2f}/{five:.2f}{busy}"


async def bare_loop(seconds: float, rate: float) -> tuple[float, float]:
    """The machine's own floor: an empty asyncio loop on the agent's deadline schedule.
    Returns (fraction of ticks a full period late, p99 lateness ms)."""
    period = 1.0 / rate
    t0 = time.monotonic()
    late = []
    for k in range(1, int(seconds * rate) + 1):
        target = t0 + k * period
        delay = target - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        late.append(time.monotonic() - target)
    late.sort()
    missed = sum(1 for x in late if x >= period) / len(late)
    return missed, late[int(0.99 * (len(late) - 1))] * 1e3


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="5,10,20,40")
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--workers", type=int, default=None, help="agent processes (default: cores)")
    ap.add_argument("--json", type=Path, default=None, help="folder: one report per size")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()}")
    floor, p99 = asyncio.run(bare_loop(10.0, args.rate))
    print(
        f"floor: an empty asyncio loop at {args.rate:.0f} Hz misses {floor * 100:.2f} % of its "
        f"deadlines here (p99 {p99:.1f} ms late): no fleet can do better on this machine"
    )
    head = (
        f"{'N':>4} {'landed':>6} {'missed %':>8} {'jit p99':>8} {'cores':>6} "
        f"{'sitl':>6} {'agents':>7} {'gcs':>6} {'broker':>7} {'total':>6} {'Δair cm':>8} "
        f"{'fast×':>6}  machine"
    )
    print(head)
    print(
        f"{'':>4} {'':>6} {'':>8} {'ms':>8} {'busy':>6} {'CPU ms per drone-second':>36} "
        f"{'':>8} {'':>6}  before → after"
    )
    best = 0
    for n in (int(s) for s in args.sizes.split(",")):
        before = _load()
        r = asyncio.run(one(n, args.rate, args.workers))
        if args.json is not None:
            args.json.mkdir(parents=True, exist_ok=True)
            (args.json / f"wire-{n}.json").write_text(json.dumps(r, indent=1, default=str))
        lp, cpu = r["loop_deadline_misses"], r["cpu"]
        per = cpu["per_drone_ms_per_s"]
        fc = r["fast_comparison"]
        miss = (lp["fraction"] or 0.0) * 100
        if not r["flown"]:
            print(f"{n:>4} not flown: {r['start_refused'] or r['events'][-3:]}", flush=True)
            continue
        ok = r["landed"]["all"] and miss < 1.0
        if ok:
            best = max(best, n)
        print(
            f"{n:>4} {r['landed']['count']:>6} {miss:>8.2f} {lp['jitter_p99_ms_max']:>8.1f} "
            f"{cpu['cores_busy']:>6.2f} {per['sitl']:>6.1f} {per['agents']:>7.1f} "
            f"{per.get('gcs', 0):>6.1f} {per.get('broker', 0):>7.1f} {sum(per.values()):>6.1f} "
            f"{fc['airborne_rms_delta_m'] * 100:>8.2f} {fc['wall_ratio']:>6}  "
            f"{before} → {_load()}",
            flush=True,
        )
    print(f"load average after: {os.getloadavg()}")
    print(f"largest fleet in real time with < 1 % missed deadlines: {best or 'none of the sizes'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
