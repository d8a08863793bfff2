"""The GCS benchmark's printed report: latency distributions, the slowest requests
taken apart, and the figures against the targets (bench_gcs.py)."""

from __future__ import annotations

import argparse
import os
import statistics
from bisect import bisect_left, bisect_right
from typing import Any

from bench.gcs_load import PROBE_S

LOOP_PROBE_S = 0.005  # s, the GCS event-loop probe's sleep


def pct(xs: list[float], p: float) -> float:
    """Nearest-rank percentile (p in 0..1); 0.0 for no samples."""
    if not xs:
        return 0.0
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, int(len(xs) * p + 0.999999) - 1))]


def dist(xs: list[float]) -> str:
    ms = [x * 1e3 for x in xs]
    return (
        f"n={len(xs)} p50 {pct(ms, 0.5):.1f}  p95 {pct(ms, 0.95):.1f}  "
        f"p99 {pct(ms, 0.99):.1f}  max {max(ms, default=0.0):.1f} ms"
    )


def window(rows: list[Any], t0: float, t1: float) -> list[Any]:
    """Rows (sorted by wall time, their first field) that start in [t0, t1]."""
    keys = [r[0] for r in rows]
    return rows[bisect_left(keys, t0) : bisect_right(keys, t1)]


# -- one phase ------------------------------------------------------------------------------------
def explain(r: dict[str, Any], top: int) -> None:
    """The slowest requests, taken apart by what happened while each was in flight."""
    w = r["watch"]
    reqs, lag, ing, gcs, prb = w["requests"], w["lag"], w["ingest"], w["gc"], r["probe"]
    builds = w["builds"]
    print(
        f"    slowest {top} (client / in the GCS / during it: max loop lag, ingest, GC, "
        "body rebuild, probe):"
    )
    gcs_rows = [row for row in r["rows"] if row[3] != "floor"]
    for t, dt, cpu, kind, _ in sorted(gcs_rows, key=lambda x: -x[1])[:top]:
        t1 = t + dt
        srv = [d for s, d in window(reqs, t - 0.001, t1)]
        lag_in = [x for _, x in window(lag, t, t1 + LOOP_PROBE_S)]
        ing_in = window(ing, t - 0.05, t1)
        gc_in = [d for s, _, d in window(gcs, t - 0.05, t1) if s + d > t]
        prb_in = [x for _, x in window(prb, t - PROBE_S, t1)]
        b_in = [d for _, d in window(builds, t - 0.01, t1)]
        ing_ms = [x * 1e3 for _, x, _ in ing_in]
        print(
            f"      {dt * 1e3:5.1f} ms {kind:6s} (client CPU {cpu * 1e3:.1f}) / "
            f"{(max(srv) * 1e3 if srv else float('nan')):5.1f} ms / "
            f"lag {max(lag_in, default=0) * 1e3:4.1f}, ingest {len(ing_in)} reads "
            f"{sum(ing_ms):4.1f} ms (max {max(ing_ms, default=0):.1f}), "
            f"GC {sum(gc_in) * 1e3:.1f}, build {sum(b_in) * 1e3:.1f}, "
            f"probe {max(prb_in, default=0) * 1e3:.1f} ms"
        )


def ours(r: dict[str, Any], a: argparse.Namespace) -> float:
    """Cores this benchmark's processes used in a phase (GCS, publishers, broker, poller,
    hogs); the machine's busy cores minus this is the other work on the machine."""
    ld = r["load"]
    return float(ld["gcs"] + r["pub_cpu"] + ld["mosq"] + r["poll_cpu"] / a.seconds + ld["hogs"])


def report(r: dict[str, Any], a: argparse.Namespace) -> None:
    ld, w = r["load"], r["watch"]
    if r["hz"]:
        offered = a.vehicles * r["hz"]
        print(
            f"\n[{r['name']}] {a.vehicles} vehicles x {r['hz']:g} Hz for {a.seconds:g} s "
            f"(offered {offered:,.0f} msg/s)"
        )
        print(
            f"  ingest {r['ingested'] / a.seconds:,.0f} msg/s "
            f"({r['ingested']:,} of {r['sent']:,} published = {r['ingested'] / r['sent']:.1%})"
        )
    else:
        print(f"\n[{r['name']}] {r['n_vehicles']} vehicles known, none publishing, {a.seconds:g} s")
    per = ld["gcs"] * ld["dt"] / r["ingested"] * 1e6 if r["ingested"] else 0.0
    print(
        f"  GCS CPU {ld['gcs']:.0%} of one core ({per:.1f} us per message, all work "
        f"included); publishers {r['pub_cpu']:.0%}, Mosquitto {ld['mosq']:.0%}, "
        f"poller {r['poll_cpu'] / a.seconds:.0%}, hogs {ld['hogs']:.0%}"
    )
    psi = "n/a" if ld["psi"] is None else f"{ld['psi']:.0%}"
    own = ours(r, a)
    print(
        f"  machine: load average {ld['la'][0][0]:.2f} -> {ld['la'][1][0]:.2f}, "
        f"CPU busy {ld['busy']:.2f} of {os.cpu_count()} cores (ours ~{own:.2f}, "
        f"others ~{max(0.0, ld['busy'] - own):.2f}), some task waiting for a CPU {psi} of the time"
    )
    lags = r["lags"]
    if lags and r["hz"]:
        first, last = lags[0], lags[-1]
        print(
            f"  lag (receive - agent t): median {statistics.median(r['all_lags']) * 1e3:.1f} ms, "
            f"p99 {pct(r['all_lags'], 0.99) * 1e3:.1f} ms; median first 0.5 s "
            f"{first[1] * 1e3:.1f} ms -> last 0.5 s {last[1] * 1e3:.1f} ms "
            f"({'no growing lag' if last[1] < max(0.1, 2 * first[1]) else 'LAG GROWS'})"
        )
    rows = r["rows"]
    print(
        f"  GET /fleet ({r['n_vehicles']} vehicles, {r['body'] / 1e3:.0f} kB, every "
        f"{a.poll_ms:g} ms, keep-alive TCP), end to end:"
    )
    for kind, what in (("socket", "GCS, socket client"), ("httpx", "GCS, httpx client")):
        print(f"    {what:18s} {dist([dt for _, dt, _, k, _ in rows if k == kind])}")
    print(f"    {'GCS, both':18s} {dist([dt for _, dt, _, k, _ in rows if k != 'floor'])}")
    floor = [dt for _, dt, _, k, _ in rows if k == "floor"]
    print(f"    {'floor server':18s} {dist(floor)}  (same bytes from a bare socket process)")
    print(f"    inside the GCS (ASGI) {dist([d for _, d in w['requests']])}")
    lag = dist([x for _, x in w["lag"]])
    print(f"  GCS event-loop lag ({LOOP_PROBE_S * 1e3:g} ms sleep, how late it wakes) {lag}")
    print(f"  poller's own sleeps woke late by {dist([o for *_, o in rows[1:]])}")
    ing = w["ingest"]
    if ing:
        print(
            f"  telemetry socket reads: {len(ing) / a.seconds:.0f}/s, "
            f"{statistics.mean(b for _, _, b in ing) / 1e3:.1f} kB mean, "
            f"max {max(b for _, _, b in ing) / 1e3:.0f} kB; time per read "
            f"{dist([d for _, d, _ in ing])}"
        )
    pauses = w["gc"]
    gens = []
    for g in (0, 1, 2):
        ds = [d for _, gg, d in pauses if gg == g]
        gens.append(f"gen{g} {len(ds)} x max {max(ds, default=0) * 1e3:.1f} ms")
    print(f"  GC in the GCS: {', '.join(gens)}; {sum(d for *_, d in pauses) * 1e3:.0f} ms in all")
    b = w["builds"]
    print(f"  GET /fleet body rebuilds: {len(b) / a.seconds:.1f}/s, {dist([d for _, d in b])}")
    print(
        f"  scheduler probe (idle process, {PROBE_S * 1e3:g} ms sleeps), late by "
        f"{dist([x for _, x in r['probe']])}"
    )
    explain(r, a.top)
