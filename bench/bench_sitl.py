"""Benchmark of the built-in SITL (``skyform sim``).

    .venv/bin/python bench/bench_sitl.py                 # all three parts
    .venv/bin/python bench/bench_sitl.py --floor         # pymavlink floor only
    .venv/bin/python bench/bench_sitl.py --n 50,100,200 --seconds 5
    .venv/bin/python bench/bench_sitl.py --n 100 --agent   # as under --wire

1. pymavlink floor: µs to pack / to parse one message of each streamed type.
2. Real-time runs: N vehicles at real time (speedup 1, default stream rates), with a
   GCS process (another core) that heartbeats every link and counts what arrives.
   Reported: the simulator's CPU per vehicle per simulated second, the CPU share of
   one core, late/dropped ticks, and the telemetry rate delivered versus expected.
3. The largest N that holds real time: no dropped steps (a late tick is caught up
   within 5 ticks), ≥ 95 % of the expected telemetry delivered and < 90 % of one core.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import socket
import time
from multiprocessing.connection import Connection
from typing import Any

from shared.geodesy import GeoOrigin
from shared.mavlink_dialect import mav
from sim.sitl import FleetConfig, SimFleet
from sim.sitl.streams import DEFAULT_RATES_HZ
from sim.sitl.telemetry import BUILDERS
from sim.sitl.vehicle import Vehicle


def floor(repeat: int = 20000) -> dict[str, tuple[float, float]]:
    """µs to (pack, parse) one message, per streamed type, with this pymavlink."""
    v = Vehicle(1, (0.0, 0.0, 0.0), GeoOrigin(47.0, 8.0, 400.0))
    snap = v.snapshot()
    codec: Any = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    rx: Any = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    out: dict[str, tuple[float, float]] = {}
    for mid in DEFAULT_RATES_HZ:
        msg = BUILDERS[mid](snap)
        t0 = time.perf_counter()
        for _ in range(repeat):
            buf = BUILDERS[mid](snap).pack(codec)
        t1 = time.perf_counter()
        for _ in range(repeat):
            rx.parse_buffer(buf)
        t2 = time.perf_counter()
        out[msg.get_type()] = ((t1 - t0) / repeat * 1e6, (t2 - t1) / repeat * 1e6)
    return out


def _gcs(ports: list[int], seconds: float, conn: Connection, agent: bool = False) -> None:
    """A GCS on one socket: heartbeat every port at 1 Hz, count datagrams for ``seconds``.

    ``agent``: act as the companion agents of a ``--wire`` rehearsal instead: ask each
    vehicle for the agent's stream rates (``companion.pymavlink_fc.STREAM_RATES_HZ``)
    and stream a velocity setpoint to each at 25 Hz."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 << 20)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.005 if agent else 0.05)
    codec: Any = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(codec)
    setpoints: list[bytes] = []
    if agent:
        from companion.pymavlink_fc import STREAM_RATES_HZ

        for i, p in enumerate(ports):
            for mid, hz in STREAM_RATES_HZ.items():
                iv = 1e6 / hz if hz > 0 else -1.0
                cmd = mav.MAVLink_command_long_message(i + 1, 1, 511, 0, mid, iv, 0, 0, 0, 0, 0)
                s.sendto(cmd.pack(codec), ("127.0.0.1", p))
        setpoints = [
            mav.MAVLink_set_position_target_local_ned_message(
                0, i + 1, 1, 1, 0xDC7, 0, 0, 0, 0.1, 0.2, -0.1, 0, 0, 0, 0, 0
            ).pack(codec)
            for i in range(len(ports))
        ]
    conn.send("ready")
    start = time.monotonic()
    next_hb = start
    next_sp = start
    counting_from = start + 1.0  # let every vehicle learn its peer first
    count = 0
    while True:
        now = time.monotonic()
        if now >= next_hb:
            for p in ports:
                s.sendto(hb, ("127.0.0.1", p))
            next_hb += 1.0
        if setpoints and now >= next_sp:
            for p, sp in zip(ports, setpoints, strict=True):
                s.sendto(sp, ("127.0.0.1", p))
            next_sp += 0.04
        if now >= counting_from + seconds:
            break
        try:
            s.recv(4096)
        except TimeoutError:
            continue
        if now >= counting_from:
            count += 1
    s.close()
    conn.send(count / seconds)


async def realtime(n: int, seconds: float, links: int, agent: bool = False) -> dict[str, float]:
    cfg = FleetConfig(
        ideal=True, n=n, base_port=0, gcs_base_port=0, gcs_link=links == 2 and not agent
    )
    async with SimFleet(cfg) as fleet:
        ports = fleet.api_ports + (fleet.gcs_ports if links == 2 and not agent else [])
        parent, child = mp.Pipe()
        proc = mp.get_context("spawn").Process(target=_gcs, args=(ports, seconds, child, agent))
        proc.start()
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, parent.recv)  # "ready"
        await asyncio.sleep(1.0)
        c0, w0, s0 = time.process_time(), time.monotonic(), fleet.sim_time
        st0 = (fleet.stats.late_ticks, fleet.stats.dropped_steps)
        await asyncio.sleep(seconds)
        c1, w1, s1 = time.process_time(), time.monotonic(), fleet.sim_time
        late = fleet.stats.late_ticks - st0[0]
        dropped = fleet.stats.dropped_steps - st0[1]
        rate = float(await loop.run_in_executor(None, parent.recv))
        proc.join(5)
    if agent:
        from companion.pymavlink_fc import STREAM_RATES_HZ

        top = fleet.max_stream_hz  # the fastest a stream is sent (the telemetry sub-tick)
        got = {m: min(hz, top) for m, hz in STREAM_RATES_HZ.items()}
        expected = sum({**DEFAULT_RATES_HZ, **got}.values()) * n
    else:
        expected = sum(DEFAULT_RATES_HZ.values()) * n * links
    sim_s = s1 - s0
    return {
        "n": n,
        "cpu_share": (c1 - c0) / (w1 - w0),
        "cpu_us_per_vehicle_s": (c1 - c0) / (n * sim_s) * 1e6,
        "rtf": sim_s / (w1 - w0),
        "late_ticks": late,
        "dropped_steps": dropped,
        "rx_rate": rate,
        "rx_expected": expected,
    }


def holds(r: dict[str, float]) -> bool:
    return (
        r["dropped_steps"] == 0 and r["rx_rate"] >= 0.95 * r["rx_expected"] and r["cpu_share"] < 0.9
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--floor", action="store_true", help="only the pymavlink floor")
    ap.add_argument("--n", default="50,100,200,254", help="fleet sizes (≤ 254 per process)")
    ap.add_argument("--seconds", type=float, default=5.0, help="measured wall seconds per run")
    ap.add_argument("--links", type=int, choices=(1, 2), default=2, help="links with a GCS")
    ap.add_argument(
        "--agent",
        action="store_true",
        help="one link per vehicle as in --wire: the agent's stream rates, setpoints at 25 Hz",
    )
    args = ap.parse_args()

    print(f"pymavlink floor ({mav.__name__}; fastcrc {'on' if _fastcrc() else 'off'}):")
    fl = floor()
    for name, (pack, parse) in fl.items():
        print(f"  {name:22s} build+pack {pack:6.1f} µs   parse {parse:6.1f} µs")
    rates = DEFAULT_RATES_HZ
    names = {
        BUILDERS[m](Vehicle(1, (0, 0, 0), GeoOrigin(0, 0, 0)).snapshot()).get_type(): m
        for m in rates
    }
    pack_per_link_s = sum(fl[name][0] * rates[mid] for name, mid in names.items())
    print(
        f"  floor at default rates ({sum(rates.values()):.1f} msg/s per link): "
        f"{pack_per_link_s:.0f} µs CPU per link-second to pack"
    )
    if args.floor:
        return
    what = (
        "1 link per vehicle with an agent (its stream rates, 25 Hz setpoints)"
        if args.agent
        else f"{args.links} link(s) per vehicle with a GCS"
    )
    print(f"\nreal-time runs ({what}, {args.seconds} s each):")
    best = 0
    last: dict[str, float] | None = None
    for n in (int(x) for x in args.n.split(",")):
        r = asyncio.run(realtime(n, args.seconds, args.links, args.agent))
        ok = holds(r)
        best = n if ok else best
        last = r if ok else last
        floor_share = (
            pack_per_link_s
            * (1 if args.agent else args.links)
            / 1e6
            / (r["cpu_us_per_vehicle_s"] / 1e6)
        )
        print(
            f"  N={n:4d}: CPU {r['cpu_share'] * 100:5.1f} % of a core, "
            f"{r['cpu_us_per_vehicle_s']:6.0f} µs per vehicle-second "
            f"(pack floor {floor_share * 100:4.1f} % of it), RTF {r['rtf']:.3f}, "
            f"late {r['late_ticks']:.0f}, dropped {r['dropped_steps']:.0f}, "
            f"telemetry {r['rx_rate']:.0f}/{r['rx_expected']:.0f} msg/s "
            f"({r['rx_rate'] / r['rx_expected'] * 100:.0f} %) {'holds' if ok else 'FALLS BEHIND'}"
        )
        if not ok:
            break
    print(f"\nlargest N run that holds real time: {best} (254 is MAVLink's limit per network)")
    if last is not None:
        per_vehicle = last["cpu_us_per_vehicle_s"] * 1e-6
        print(
            f"projected from N={last['n']:.0f}: one core is 90 % busy at "
            f"N ≈ {0.9 / per_vehicle:.0f} "
            "(beyond 254, run one `skyform sim` per 254-vehicle network on other ports)"
        )


def _fastcrc() -> bool:
    try:
        import fastcrc  # noqa: F401
    except ImportError:
        return False
    return True


if __name__ == "__main__":
    main()
