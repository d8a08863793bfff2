"""Rehearsal speed: realtime factor and drone-steps/s vs fleet size, and a per-drone loop.

    PYTHONPATH=. .venv/bin/python bench/bench_rehearsal.py [--sizes 10 100 1000 10000]
        [--seconds 600] [--budget 120] [--threads 1]

Each size flies a generated hover-and-hold show (``--seconds`` long, shortened for
large fleets so that a size takes about ``--budget`` CPU seconds) at 50 Hz in moderate
wind (``moderate``: steady 6 m/s with shear, Dryden turbulence, gusts; downwash on;
actuator spread ±30 %). Reported per size: wall and CPU time (``time.process_time``:
what this process used, less sensitive to a shared machine), × real time (show
seconds per wall second, as in the report, and per CPU second), ms per step,
drone-steps/s, the process's peak RSS so far, and a per-phase breakdown of the CPU
time per step (``rehearse(phases=...)``). The ratio row runs the same controller and
plant with N = 1 objects in a plain Python loop over the drones, in the same run.

``--threads`` sets OPENBLAS_NUM_THREADS before numpy loads (default 1): the rehearsal
has no BLAS-sized work in its loop, and on a small shared machine an idle-spinning BLAS
thread pool costs more than it gives (set-up matrix work was 25x slower with 2 threads
here). ``--threads 0`` leaves the environment alone.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":  # before numpy is imported anywhere
    _t = sys.argv[sys.argv.index("--threads") + 1] if "--threads" in sys.argv else "1"
    if _t != "0":
        os.environ["OPENBLAS_NUM_THREADS"] = _t
        os.environ["OMP_NUM_THREADS"] = _t

import argparse
import resource
import time

import numpy as np

from shared.control.factory import make_controller
from shared.control.gains import CommandLimits, Gains
from shared.control.types import FleetState, NeighbourInputs, Reference
from shared.show import parse_show
from shared.show.evaluate import compile_show
from shared.show.generate import generate
from shared.topology import build_graph
from sim.physics.plant import make_plant
from sim.rehearsal import RehearsalConfig, rehearse
from tests.sim.rehearsal.test_compare import _hover_show

RATE = 50.0
PHASES = ("setup", "reference", "control", "wind", "plant", "metrics", "separation")


def per_drone_loop(n: int, steps: int) -> float:
    """drone-steps/s (CPU) of the same step done drone by drone (N = 1 objects each)."""
    show = parse_show(_hover_show(n, 20.0))
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    lim = CommandLimits.from_show(show.limits)
    ctrls = [make_controller("smdo-dsc", 1, Gains(), lim) for _ in range(n)]
    plants = [make_plant("multirotor", cs.homes[i : i + 1]) for i in range(n)]
    c0 = time.process_time()
    for k in range(steps):
        ref = cs.reference(k / RATE)
        states = [p.state() for p in plants]
        pos = np.concatenate([s.pos for s in states])
        vel = np.concatenate([s.vel for s in states])
        for i in range(n):
            nb = graph.nbr[i : i + 1]
            r1 = Reference(ref.pos[i : i + 1], ref.vel[i : i + 1], ref.acc[i : i + 1],
                           ref.leader_pos, ref.leader_vel, ref.offset[i : i + 1],
                           ref.offset_vel[i : i + 1])  # fmt: skip
            ni = NeighbourInputs(pos[nb], vel[nb], ref.pos[nb], ref.vel[nb],
                                 graph.weight[i : i + 1], graph.pin[i : i + 1])  # fmt: skip
            cmd = ctrls[i].step(FleetState(pos[i : i + 1], vel[i : i + 1]), r1, ni, 1 / RATE)
            plants[i].step(1 / RATE, cmd, np.zeros((1, 3)))
    return n * steps / (time.process_time() - c0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--budget", type=float, default=120.0, help="CPU s per size (estimated)")
    ap.add_argument("--threads", default="1", help="OPENBLAS_NUM_THREADS (0: leave it)")
    ap.add_argument("--morph", type=int, nargs="*", default=[1000], help="grid-show sizes")
    ap.add_argument("--loop-drones", type=int, default=100)
    args = ap.parse_args()
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    print(f"hover show, wind=moderate, tau_spread=0.3, {RATE:.0f} Hz, OPENBLAS_NUM_THREADS={blas}")
    print(f"{'N':>6} {'show s':>7} {'wall s':>7} {'cpu s':>7} {'× real':>7} {'× cpu':>7} "
          f"{'ms/step':>8} {'drone-steps/s':>14} {'RSS MiB':>8}")  # fmt: skip
    rates: dict[int, float] = {}
    breakdown: dict[int, dict[str, float]] = {}
    for n in args.sizes:
        # A short probe estimates the CPU cost per drone-step so big fleets fit the budget.
        c0 = time.process_time()
        rehearse(parse_show(_hover_show(n, 4.0)), RehearsalConfig(wind="moderate"), planned=None)
        per = (time.process_time() - c0) / (n * 4.0 * RATE)
        dur = float(min(args.seconds, max(10.0, args.budget / (per * n * RATE))))
        show = parse_show(_hover_show(n, round(dur, 1)))
        cfg = RehearsalConfig(wind="moderate", tau_spread=0.3)
        phases: dict[str, float] = {}
        c0, w0 = time.process_time(), time.perf_counter()
        rep = rehearse(show, cfg, phases=phases).scored().to_json()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        steps = show.duration * RATE
        rates[n] = n * steps / cpu
        breakdown[n] = {k: 1000 * v / steps for k, v in phases.items()}
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{n:>6} {show.duration:7.0f} {wall:7.1f} {cpu:7.1f} {show.duration / wall:7.1f} "
              f"{show.duration / cpu:7.1f} {1000 * cpu / steps:8.3f} {rates[n]:14.0f} "
              f"{rss:8.0f}")  # fmt: skip
        sys.stdout.flush()
        assert rep["drones"] == n
    print("\nCPU ms per step by phase (setup: everything before the loop, spread over the steps)")
    print(f"{'N':>6} " + " ".join(f"{p:>10}" for p in PHASES))
    for n, b in breakdown.items():
        print(f"{n:>6} " + " ".join(f"{b.get(p, 0.0):10.3f}" for p in PHASES))
    if args.morph:
        print("\ngenerated grid show (morphing shapes, turning structure), same settings")
        print(f"{'N':>6} {'show s':>7} {'cpu s':>7} {'× cpu':>7} {'ms/step':>8}")
    for n in args.morph:
        show = parse_show(generate("grid", n))
        c0 = time.process_time()
        rehearse(show, RehearsalConfig(wind="moderate", tau_spread=0.3))
        cpu = time.process_time() - c0
        steps = show.duration * RATE
        print(f"{n:>6} {show.duration:7.0f} {cpu:7.1f} {show.duration / cpu:7.1f} "
              f"{1000 * cpu / steps:8.3f}")  # fmt: skip
        sys.stdout.flush()
    m = args.loop_drones
    loop = per_drone_loop(m, 50)
    vec = rates.get(m)
    ratio = f"{vec / loop:.1f}×" if vec else f"n/a (add {m} to --sizes)"
    print(f"\nper-drone Python loop, N={m}: {loop:.0f} drone-steps/s (CPU); "
          f"vectorised/loop = {ratio}")  # fmt: skip


if __name__ == "__main__":
    main()
