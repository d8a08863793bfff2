"""Rehearsal speed: realtime factor and drone-steps/s vs fleet size, and a per-drone loop.

    .venv/bin/python bench/bench_rehearsal.py [--sizes 10 100 1000 10000] [--seconds 600]

Each size flies a generated hover-and-hold show (``--seconds`` long, shortened for
large fleets with ``--budget``) at 50 Hz in moderate wind; the ratio row runs the same
controller and plant with N = 1 objects in a plain Python loop over the drones.
Peak memory is the process's max RSS.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from shared.control.factory import make_controller
from shared.control.gains import CommandLimits, Gains
from shared.show import parse_show
from shared.show.evaluate import compile_show
from shared.topology import build_graph
from sim.plant import make_plant
from sim.rehearsal import RehearsalConfig, rehearse
from tests.test_rehearsal_compare import _hover_show


def per_drone_loop(n: int, steps: int) -> float:
    """drone-steps/s of the same step done drone by drone (N = 1 controller and plant each)."""
    show = parse_show(_hover_show(n, 20.0))
    cs = compile_show(show)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    lim = CommandLimits.from_show(show.limits)
    ctrls = [make_controller("smdo-dsc", 1, Gains(), lim) for _ in range(n)]
    plants = [make_plant("multirotor", cs.homes[i : i + 1]) for i in range(n)]
    t0 = time.perf_counter()
    for k in range(steps):
        ref = cs.reference(k * 0.02)
        states = [p.state() for p in plants]
        pos = np.concatenate([s.pos for s in states])
        vel = np.concatenate([s.vel for s in states])
        from shared.control.types import FleetState, NeighbourInputs, Reference

        for i in range(n):
            nb = graph.nbr[i : i + 1]
            r1 = Reference(ref.pos[i : i + 1], ref.vel[i : i + 1], ref.acc[i : i + 1],
                           ref.leader_pos, ref.leader_vel, ref.offset[i : i + 1],
                           ref.offset_vel[i : i + 1])  # fmt: skip
            ni = NeighbourInputs(pos[nb], vel[nb], ref.pos[nb], ref.vel[nb],
                                 graph.weight[i : i + 1], graph.pin[i : i + 1])  # fmt: skip
            cmd = ctrls[i].step(FleetState(pos[i : i + 1], vel[i : i + 1]), r1, ni, 0.02)
            plants[i].step(0.02, cmd, np.zeros((1, 3)))
    return n * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--budget", type=float, default=120.0, help="max wall s per size (est.)")
    args = ap.parse_args()
    print(
        f"{'N':>6} {'show s':>7} {'wall s':>8} {'× real':>8} {'drone-steps/s':>14} {'RSS MiB':>8}"
    )
    vec_rate = {}
    for n in args.sizes:
        dur = args.seconds
        # estimate from a short probe so big fleets finish within the budget
        probe = rehearse(parse_show(_hover_show(n, 4.0)), RehearsalConfig(wind="moderate"))
        rate = n * 4.0 * 50 / probe.report["wall_s"]
        dur = float(min(dur, max(10.0, args.budget * rate / (n * 50))))
        show = parse_show(_hover_show(n, round(dur, 1)))
        rep = rehearse(show, RehearsalConfig(wind="moderate", tau_spread=0.3)).report
        ds = n * dur * 50 / rep["wall_s"]
        vec_rate[n] = ds
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{n:>6} {dur:7.0f} {rep['wall_s']:8.1f} {rep['realtime_factor']:8.2f} "
              f"{ds:14.0f} {rss:8.0f}")  # fmt: skip
    loop = per_drone_loop(100, 50)
    print(f"per-drone Python loop, N=100: {loop:.0f} drone-steps/s; vectorised/loop = "
          f"{vec_rate.get(100, float('nan')) / loop:.1f}×")  # fmt: skip


if __name__ == "__main__":
    main()
