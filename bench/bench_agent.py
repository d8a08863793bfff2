"""Benchmark of one companion agent's control tick (``skyform agent``).

    .venv/bin/python bench/bench_agent.py                  # all parts
    .venv/bin/python bench/bench_agent.py --ticks 20000 --seconds 20
    .venv/bin/python bench/bench_agent.py --profile        # cProfile of the tick

1. Floor: pymavlink µs to parse one LOCAL_POSITION_NED plus pack one
   SET_POSITION_TARGET_LOCAL_NED, the least any MAVLink agent does per tick.
2. CPU per control tick (thread CPU time, so other processes' load does not count),
   the agent's own code on real loopback sockets: telemetry
   decode (LOCAL_POSITION_NED every tick, HEARTBEAT every 25th), two neighbour packets
   verified and decoded, ``Agent.tick`` (failsafe checks, show reference, SMDO + DSC,
   clip, setpoint encode + send, own neighbour packet encode + send to two peers).
   Reported p50 / p99 / mean µs, the share of the control law (``controller.step``,
   shared/control) and the rest (the agent's own I/O and glue), and the ratio to the
   floor. Target: under 500 µs per tick.
3. Loop jitter at 50 Hz: the agent's own deadline scheduler (``Agent._control_loop``)
   for ``--seconds`` with the same work fed at 50 Hz; p50 / p99 ms late, and the tick's
   thread CPU there (higher than in 2. on a VM: a tick after a 20 ms sleep runs cold).
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import json
import os
import pstats
import socket
import time
from typing import Any

import numpy as np

from companion.agent import Agent, AgentConfig, show_id_of
from companion.autopilot import parse_fc_url
from companion.backends import make_autopilot
from companion.ground_link import LoadShow, StandaloneLink
from companion.lifecycle import Phase
from companion.neighbours import Peer
from shared.mavlink_dialect import mav
from shared.neighbour_packet import NeighbourPacket, encode

KEY = b"bench-key" * 4


def bench_show(duration: float = 3600.0) -> str:
    """Three drones 3 m apart, complete graph (two neighbours each), a long slow leg."""
    return json.dumps(
        {
            "format": "skyform-show/1",
            "name": "bench",
            "drones": 3,
            "duration": duration,
            "leader": {
                "keyframes": [
                    {"t": 0.0, "pos": [0, 0, 5]},
                    {"t": duration, "pos": [40, 0, 10]},
                ]
            },
            "formations": {
                "keyframes": [{"t": 0.0, "offsets": [[0, -3, 0], [0, 0, 0], [0, 3, 0]]}]
            },
            "topology": {"kind": "complete", "pinned": "all"},
        }
    )


def floor(repeat: int = 20000) -> float:
    """µs to parse one LOCAL_POSITION_NED and pack one SET_POSITION_TARGET_LOCAL_NED."""
    fc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    ag = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    buf = mav.MAVLink_local_position_ned_message(1, 1, 2, -3, 0.1, 0.2, 0.3).pack(fc)
    sp = mav.MAVLink_set_position_target_local_ned_message(
        1, 1, 1, 1, 0xDC7, 0, 0, 0, 1.0, 2.0, 3.0, 0, 0, 0, 0, 0
    )
    t = time.perf_counter()
    for _ in range(repeat):
        ag.parse_buffer(buf)
        sp.pack(ag)
    return (time.perf_counter() - t) / repeat * 1e6


class _Sink(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.n = 0

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.n += 1


class Rig:
    """One agent in the show phase over loopback sockets; ``feed()`` + ``tick()`` = one tick."""

    def __init__(self) -> None:
        self.k = 0

    async def open(self) -> Rig:
        loop = asyncio.get_running_loop()
        self.sinks = []
        ports = []
        for _ in range(3):  # the autopilot and the two neighbours
            tr, proto = await loop.create_datagram_endpoint(_Sink, local_addr=("127.0.0.1", 0))
            self.sinks.append((tr, proto))
            ports.append(tr.get_extra_info("sockname")[1])
        show = bench_show()
        sid = show_id_of(show)
        cfg = AgentConfig(
            sysid=2, fc=parse_fc_url(f"udpout://127.0.0.1:{ports[0]}"), peers=None, rate=50.0
        )
        self.agent = a = Agent(cfg, StandaloneLink(), make_autopilot(cfg))
        await a.open()
        a._load(LoadShow("load", show, 2, KEY, sid))
        a.set_peers({1: Peer(1, 1, "127.0.0.1", ports[1]), 3: Peer(3, 3, "127.0.0.1", ports[2])})
        await a.fc.__aenter__()
        assert a.show is not None
        a.show.start_utc = time.time() - 10.0
        a.life.phase = Phase.SHOW
        fc: Any = a.fc
        fc.flavour = fc.expect = None
        # What the vehicle and the neighbours would send, encoded ahead (their cost).
        vc = mav.MAVLink(None, srcSystem=2, srcComponent=1)
        # The agent's reference holds its own slot in row 0 and its neighbours (slots 1
        # and 3, table order) in rows 1 and 2: the drone sits on its own reference, so
        # the tick does a tracking drone's work, not a saturated one's.
        ref = a.core.reference(10.0).pos
        home = a.show.home
        p = ref[0] - home
        # time_boot_ms advances 20 ms a message, as a real stream's does (a boot time that
        # goes back reads as an autopilot reboot and drops the link)
        self.lpn = [
            mav.MAVLink_local_position_ned_message(
                1000 + 20 * k, float(p[0]), float(p[1]), float(-p[2]), 0.1, 0.0, -0.05
            ).pack(vc)
            for k in range(60_000)
        ]
        self.hb = mav.MAVLink_heartbeat_message(2, 12, 129 | 1, 6 << 16, 4, 3).pack(vc)
        self.nb = [
            [
                encode(
                    NeighbourPacket(s, sid, k + 1, 10.0 + k * 0.02, tuple(ref[row]), (0.1, 0, 0)),
                    KEY,
                )
                for k in range(60_000)
            ]
            for s, row in ((1, 1), (3, 2))
        ]
        self.fc_addr = ("127.0.0.1", ports[0])  # every datagram comes from the autopilot
        fc.on_datagram(self.hb, self.fc_addr)
        fc.handshakes = 1
        return self

    def feed(self) -> None:
        a = self.agent
        fc: Any = a.fc
        k = self.k
        self.k += 1
        fc.on_datagram(self.lpn[k], self.fc_addr)
        if k % 25 == 0:
            fc.on_datagram(self.hb, self.fc_addr)
        assert a.nlink is not None
        a.nlink.on_datagram(self.nb[0][k])
        a.nlink.on_datagram(self.nb[1][k])

    async def tick(self) -> None:
        self.agent.tick(0.02)

    def close(self) -> None:
        a = self.agent
        if a.nlink is not None:
            a.nlink.close()
        a._probe.close()
        for tr, _ in self.sinks:
            tr.close()


async def cpu_per_tick(ticks: int) -> dict[str, float]:
    rig = await Rig().open()
    a = rig.agent
    assert a.show is not None
    ctrl = a.show.controller
    inner = ctrl.step
    spent = [0.0]

    def timed(*args: Any, **kw: Any) -> Any:
        t = time.thread_time()
        r = inner(*args, **kw)
        spent[0] += time.thread_time() - t
        return r

    ctrl.step = timed  # type: ignore[method-assign]
    for _ in range(200):  # warm up
        rig.feed()
        await rig.tick()
    spent[0] = 0.0
    out = np.empty(ticks)
    for i in range(ticks):
        t = time.thread_time()  # CPU time: the machine is shared, wall time is not ours
        rig.feed()
        await rig.tick()
        out[i] = time.thread_time() - t
    ctrl.step = inner  # type: ignore[method-assign]
    assert a.life.phase is Phase.SHOW, a.life.phase
    assert a.failsafe == "", a.failsafe
    assert a.nlink is not None
    assert a.nlink.accepted >= 2 * ticks
    # On its reference (the leader creeps 1 cm/s), so no command saturates.
    assert max(a.stats.track_err[-ticks:]) < 0.2, max(a.stats.track_err[-ticks:])
    assert a.show.table.slots == [1, 3], a.show.table.slots
    us = out * 1e6
    res = {
        "tick_p50_us": float(np.percentile(us, 50)),
        "tick_p99_us": float(np.percentile(us, 99)),
        "tick_mean_us": float(us.mean()),
        "control_law_mean_us": spent[0] / ticks * 1e6,
        "setpoints_sent": float(a.stats.setpoints),
    }
    rig.close()
    return res


async def jitter(seconds: float) -> dict[str, float]:
    rig = await Rig().open()
    a = rig.agent

    async def feeder() -> None:
        while True:
            rig.feed()
            await asyncio.sleep(0.02)

    f = asyncio.create_task(feeder())
    c = asyncio.create_task(a._control_loop())
    await asyncio.sleep(seconds)
    c.cancel()
    f.cancel()
    s = a.loop_stats.summary()
    s["ticks"] = float(a.stats.ticks)
    rig.close()
    return s


async def profile(ticks: int) -> None:
    rig = await Rig().open()
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(ticks):
        rig.feed()
        await rig.tick()
    pr.disable()
    pstats.Stats(pr).sort_stats("cumulative").print_stats(30)
    rig.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--ticks", type=int, default=10000)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    if args.profile:
        asyncio.run(profile(args.ticks))
        return
    fl = floor()
    print(f"floor (parse LOCAL_POSITION_NED + pack SET_POSITION_TARGET_LOCAL_NED): {fl:.1f} µs")
    cpu = asyncio.run(cpu_per_tick(args.ticks))
    print(
        f"CPU per tick over {args.ticks} ticks: p50 {cpu['tick_p50_us']:.0f} µs, "
        f"p99 {cpu['tick_p99_us']:.0f} µs, mean {cpu['tick_mean_us']:.0f} µs "
        f"({cpu['tick_mean_us'] / fl:.1f}× the floor); control law (SMDO + DSC) "
        f"{cpu['control_law_mean_us']:.0f} µs = "
        f"{cpu['control_law_mean_us'] / cpu['tick_mean_us']:.0%} of the tick, the rest "
        f"(agent I/O and glue) {cpu['tick_mean_us'] - cpu['control_law_mean_us']:.0f} µs; "
        f"target < 500 µs: {'met' if cpu['tick_p50_us'] < 500 else 'MISSED'}"
    )
    j = asyncio.run(jitter(args.seconds))
    nan = float("nan")
    print(
        f"50 Hz loop for {args.seconds:.0f} s ({j.get('ticks', 0):.0f} ticks): jitter p50 "
        f"{j.get('jitter_p50_ms', nan):.2f} ms, p99 {j.get('jitter_p99_ms', nan):.2f} ms, "
        f"CPU p50 {j.get('cpu_p50_ms', nan) * 1e3:.0f} µs, p99 "
        f"{j.get('cpu_p99_ms', nan) * 1e3:.0f} µs, skipped {j.get('skipped', 0):.0f}"
    )
    print(f"({os.cpu_count()} CPUs, {socket.gethostname()})")


if __name__ == "__main__":
    main()
