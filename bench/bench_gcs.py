"""GCS benchmark (issue 7, Speed): telemetry ingest from simulated vehicles over a real
Mosquitto, GET /fleet p99 under that load, ingest at >= 10 000 msg/s, upload+validate of
a 1000-drone show.

    .venv/bin/python bench/bench_gcs.py [--vehicles 1000] [--hz 5] [--seconds 10]
                                        [--high-hz 12] [--no-upload]

Processes, so that the load generator cannot starve the GCS and the GCS's CPU is its own:

* this process: the GCS exactly as ``skyform gcs`` runs it (``create_app`` served by
  uvicorn on a TCP port, MQTT link to the broker); it only samples counters twice a
  second, and its CPU time (``time.process_time``) is reported as the GCS's CPU;
* Mosquitto (``/usr/sbin/mosquitto``) on a free port;
* publishers (one process per 500 vehicles): raw MQTT 3.1.1 sockets, one
  ``Telemetry(...).encode()`` per message as an agent makes it, QoS 0, at a fixed rate,
  each vehicle's 5 Hz spread over the period in 20 ms slices (agents are not in step);
* an HTTP client process polling ``GET /api/v1/fleet`` every 50 ms over TCP (keep-alive),
  timing each request end to end; another one for the upload.

Lag = GCS receive time - the agent's ``t`` in the sample, for every vehicle updated in the
last half second: with no growing lag its median stays flat from the first to the last
second.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import json
import multiprocessing as mp
import os
import shutil
import socket
import statistics
import sys
import tempfile
import time
from multiprocessing.queues import Queue
from pathlib import Path
from subprocess import DEVNULL
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.app import create_app
from gcs.broker import free_port
from gcs.settings import BrokerUrl, Settings
from gcs.telemetry_in import connect_packet
from shared.fleet_protocol import Telemetry, Topics

TOKEN = "bench-token-0000"
SLICE_S = 0.02


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def publisher(
    port: int, sysids: list[int], hz: float, seconds: float, start: float, q: Queue[Any]
) -> None:
    """Publish telemetry for ``sysids`` at ``hz`` each from ``start`` for ``seconds``."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.sendall(connect_packet(f"bench-pub-{sysids[0]}", 0, None, None))
    assert sock.recv(4)[:1] == b"\x20"
    topics = {s: Topics.vehicle(s, "telemetry").encode() for s in sysids}
    heads = {s: len(t).to_bytes(2, "big") + t for s, t in topics.items()}
    n_slices = max(1, round(1.0 / hz / SLICE_S))
    slices = [sysids[i::n_slices] for i in range(n_slices)]
    period = 1.0 / hz / n_slices
    sent, k = 0, 0
    while time.time() < start:
        time.sleep(0.001)
    end = start + seconds
    while True:
        due = start + k * period
        if due >= end:
            break
        delay = due - time.time()
        if delay > 0:
            time.sleep(delay)
        out = []
        now = time.time()
        for s in slices[k % n_slices]:
            body = (
                heads[s]
                + Telemetry(
                    sysid=s,
                    t=now,
                    state="idle",
                    pos=(float(s), 0.0, 10.0),
                    battery=0.9,
                    link_quality=1.0,
                    clock_offset_ms=0.0,
                ).encode()
            )
            out.append(b"\x30" + _varint(len(body)) + body)
        sock.sendall(b"".join(out))
        sent += len(out)
        k += 1
    sock.sendall(b"\xe0\x00")
    sock.close()
    q.put(("sent", sent))


def poller(port: int, seconds: float, start: float, q: Queue[Any]) -> None:
    import httpx

    lat: list[float] = []
    n_vehicles = 0
    with httpx.Client(
        base_url=f"http://127.0.0.1:{port}/api/v1",
        headers={"Authorization": f"Bearer {TOKEN}"},
    ) as c:
        while time.time() < start:
            time.sleep(0.001)
        end = start + seconds
        while time.time() < end:
            s = time.perf_counter()
            r = c.get("/fleet")
            lat.append(time.perf_counter() - s)
            assert r.status_code == 200, r.status_code
            n_vehicles = len(r.json())
            time.sleep(0.05)
    q.put(("lat", lat, n_vehicles))


def uploader(port: int, data: bytes, q: Queue[Any]) -> None:
    import httpx

    with httpx.Client(headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        s = time.perf_counter()
        r = c.post(f"http://127.0.0.1:{port}/api/v1/shows", content=data, timeout=600)
        q.put(("upload", time.perf_counter() - s, r.status_code))


class _GcPauses:
    """Collector pauses in the GCS process (gen2 ones can stall every request at once)."""

    def __init__(self) -> None:
        self.pauses: list[tuple[int, float]] = []
        self._t = 0.0
        gc.callbacks.append(self._cb)

    def _cb(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t = time.perf_counter()
        else:
            self.pauses.append((info["generation"], time.perf_counter() - self._t))

    def summary(self) -> str:
        p = self.pauses
        full = [d for g, d in p if g == 2]
        self.pauses = []
        return (
            f"{len(p)} collections, max {max((d for _, d in p), default=0) * 1e3:.1f} ms; "
            f"{len(full)} full, max {max(full, default=0) * 1e3:.1f} ms"
        )


class _Timed:
    """ASGI wrapper: time spent in the GCS per GET /fleet (request in -> body sent)."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.times: list[float] = []

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["path"] != "/api/v1/fleet":
            await self.app(scope, receive, send)
            return
        s = time.perf_counter()
        await self.app(scope, receive, send)
        self.times.append(time.perf_counter() - s)


def _pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, int(len(xs) * p) - 1))]


async def _phase(
    timed: _Timed,
    gcp: _GcPauses,
    svc: Any,
    port: int,
    http_port: int,
    a: argparse.Namespace,
    hz: float,
    poll: bool,
) -> dict[str, Any]:
    ctx = mp.get_context("fork")
    q: Queue[Any] = ctx.Queue()
    ids = list(range(1, a.vehicles + 1))
    start = time.time() + 1.0
    procs = [
        ctx.Process(target=publisher, args=(port, ids[i : i + 500], hz, a.seconds, start, q))
        for i in range(0, a.vehicles, 500)
    ]
    timed.times.clear()
    gcp.summary()
    if poll:
        procs.append(ctx.Process(target=poller, args=(http_port, a.seconds, start, q)))
    for p in procs:
        p.start()
    reg = svc.registry
    await asyncio.sleep(max(0.0, start - time.time() - 0.2))  # count from before the first
    n0, c0, t0 = reg.ingested, time.process_time(), time.perf_counter()
    await asyncio.sleep(max(0.0, start - time.time()))
    lags: list[tuple[float, float, float]] = []  # (t, median, max) per half second
    all_lags: list[float] = []
    while time.perf_counter() - t0 < a.seconds:
        await asyncio.sleep(0.5)
        now = time.time()
        recent = [e.last_seen - e.tel.t for e in reg._v.values() if now - e.last_seen < 0.5]
        if recent:
            lags.append((time.perf_counter() - t0, statistics.median(recent), max(recent)))
            all_lags.extend(recent)
    await asyncio.sleep(0.5)  # let the tail drain, then count
    dt = time.perf_counter() - t0
    ingested, cpu = reg.ingested - n0, time.process_time() - c0
    out: dict[str, Any] = {"hz": hz, "dt": dt, "ingested": ingested, "cpu": cpu, "lags": lags}
    out["all_lags"] = all_lags
    sent = 0
    for _ in procs:
        msg = await asyncio.to_thread(q.get, True, 60)
        if msg[0] == "sent":
            sent += msg[1]
        else:
            out["lat"], out["n_vehicles"] = msg[1], msg[2]
    for p in procs:
        await asyncio.to_thread(p.join)
    out["sent"] = sent
    out["server"] = list(timed.times)
    out["gc"] = gcp.summary()
    return out


def _report(r: dict[str, Any], a: argparse.Namespace) -> None:
    offered = a.vehicles * r["hz"]
    print(
        f"{a.vehicles} vehicles x {r['hz']:g} Hz for {a.seconds:g} s (offered {offered:,.0f} msg/s)"
    )
    print(
        f"  ingest {r['ingested'] / a.seconds:,.0f} msg/s "
        f"({r['ingested']:,} of {r['sent']:,} published = {r['ingested'] / r['sent']:.1%})"
    )
    print(
        f"  GCS CPU {r['cpu'] / r['dt']:.0%} of one core "
        f"({r['cpu'] / max(1, r['ingested']) * 1e6:.1f} us per message, all work included)"
    )
    lags = r["lags"]
    if lags:
        first, last = lags[0], lags[-1]
        print(
            f"  lag (receive - agent t): median {statistics.median(r['all_lags']) * 1e3:.1f} ms, "
            f"p99 {_pct(r['all_lags'], 0.99) * 1e3:.1f} ms; median first 0.5 s "
            f"{first[1] * 1e3:.1f} ms -> last 0.5 s {last[1] * 1e3:.1f} ms "
            f"({'no growing lag' if last[1] < max(0.1, 2 * first[1]) else 'LAG GROWS'})"
        )
    if "lat" in r:
        lat = r["lat"]
        print(
            f"  GET /fleet ({r['n_vehicles']} vehicles, every 50 ms over TCP): n={len(lat)} "
            f"p50 {_pct(lat, 0.5) * 1e3:.1f} ms  p99 {_pct(lat, 0.99) * 1e3:.1f} ms  "
            f"max {max(lat) * 1e3:.1f} ms"
        )
        srv = r["server"]
        print(
            f"    of which inside the GCS: p50 {_pct(srv, 0.5) * 1e3:.1f} ms  "
            f"p99 {_pct(srv, 0.99) * 1e3:.1f} ms  max {max(srv) * 1e3:.1f} ms"
        )
    print(f"  GC in the GCS: {r['gc']}")


async def main(a: argparse.Namespace) -> None:
    mosq = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    tmp = Path(tempfile.mkdtemp())
    port, http_port = free_port(), free_port()
    (tmp / "m.conf").write_text(
        f"listener {port} 127.0.0.1\nallow_anonymous true\nmax_queued_messages 1000000\n"
    )
    broker = await asyncio.create_subprocess_exec(
        mosq, "-c", str(tmp / "m.conf"), stdout=DEVNULL, stderr=DEVNULL
    )
    await asyncio.sleep(0.3)
    settings = Settings(
        db=tmp / "gcs.sqlite", mqtt=BrokerUrl(port=port, embedded=False), token=TOKEN
    )
    import uvicorn

    app = create_app(settings)
    timed, gcp = _Timed(app), _GcPauses()
    server = uvicorn.Server(
        uvicorn.Config(timed, lifespan="on", host="127.0.0.1", port=http_port, log_level="warning")
    )
    serve = asyncio.create_task(server.serve())
    try:
        while not server.started:  # noqa: ASYNC110 (uvicorn exposes a flag, not an event)
            await asyncio.sleep(0.05)
        svc = app.state.gcs
        await asyncio.wait_for(svc.link.connected.wait(), 10)
        load = os.getloadavg()
        print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f}")
        print(f"GCS: uvicorn + MQTT link in pid {mp.current_process().pid}; Mosquitto :{port}")
        steady = await _phase(timed, gcp, svc, port, http_port, a, a.hz, poll=True)
        _report(steady, a)
        high = await _phase(timed, gcp, svc, port, http_port, a, a.high_hz, poll=True)
        _report(high, a)
        up = None
        if not a.no_upload:
            from sim.generate import generate

            data = json.dumps(generate("grid", 1000)).encode()
            ctx = mp.get_context("fork")
            q: Queue[Any] = ctx.Queue()
            p = ctx.Process(target=uploader, args=(http_port, data, q))
            c0 = time.process_time()
            p.start()
            msg = await asyncio.to_thread(q.get, True, 600)
            await asyncio.to_thread(p.join)
            up = (msg[1], msg[2], len(data), time.process_time() - c0)
            print(
                f"upload+validate 1000-drone grid show ({len(data) / 1e6:.1f} MB): "
                f"{up[0]:.2f} s -> {up[1]} (GCS CPU {up[3]:.2f} s)"
            )
        print("\nissue 7 targets:")
        lat = steady["lat"]
        print(
            f"  steady {a.vehicles} x {a.hz:g} Hz: "
            f"{steady['ingested'] / a.seconds:,.0f} of {a.vehicles * a.hz:,.0f} msg/s, "
            f"lag median {statistics.median(steady['all_lags']) * 1e3:.0f} ms "
            f"(first {steady['lags'][0][1] * 1e3:.0f} -> last {steady['lags'][-1][1] * 1e3:.0f} ms)"
        )
        p99 = _pct(lat, 0.99) * 1e3
        print(f"  GET /fleet p99 {p99:.1f} ms (target < 50): {'ok' if p99 < 50 else 'MISSED'}")
        rate = high["ingested"] / a.seconds
        print(
            f"  ingest {rate:,.0f} msg/s at {a.vehicles * a.high_hz:,.0f} offered "
            f"(target >= 10,000): {'ok' if rate >= 10_000 else 'MISSED'}; "
            f"GCS CPU {high['cpu'] / high['dt']:.0%} -> capacity ~"
            f"{high['ingested'] / max(1e-9, high['cpu']):,.0f} msg/s per core"
        )
        if up is not None:
            print(f"  upload+validate 1000-drone show: {up[0]:.2f} s")
    finally:
        server.should_exit = True
        with contextlib.suppress(Exception):
            await asyncio.wait_for(serve, 10)
        broker.terminate()
        await broker.wait()


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--hz", type=float, default=5.0)
    ap.add_argument("--high-hz", type=float, default=12.0, help="rate of the >= 10k msg/s run")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--no-upload", action="store_true")
    asyncio.run(main(ap.parse_args()))
