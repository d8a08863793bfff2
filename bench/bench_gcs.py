"""GCS benchmark: telemetry ingest from simulated vehicles over a real
Mosquitto, GET /fleet latency with and without that load, ingest at >= 10 000 msg/s,
upload+validate of a 1000-drone show.

    .venv/bin/python bench/bench_gcs.py [--vehicles 1000] [--hz 5] [--high-hz 12]
                                        [--seconds 20] [--poll-ms 25] [--no-upload]

Processes, so that the load generator cannot starve the GCS and the GCS's CPU is its own:

* this process: the GCS exactly as ``skyform gcs`` runs it (``create_app`` served by
  uvicorn on a TCP port, MQTT link to the broker), plus what watches it: an event-loop
  lag probe (a 5 ms sleep, how late it wakes), the time each GET /fleet spends inside the
  app (ASGI call -> body sent), the time each telemetry socket read takes to ingest, and
  the collector's pauses, all stamped with wall time;
* Mosquitto (``/usr/sbin/mosquitto``) on a free port;
* publishers (one process per 500 vehicles): raw MQTT 3.1.1 sockets, one
  ``Telemetry(...).encode()`` per message as an agent makes it, QoS 0, at a fixed rate,
  each vehicle's rate spread over the period in 20 ms slices (agents are not in step);
* an HTTP client process polling ``GET /api/v1/fleet`` every ``--poll-ms`` over TCP
  (keep-alive), alternating two real clients, each request timed end to end (request
  written -> last body byte read): a minimal socket client and httpx, so the client's
  own cost shows as the difference between the two;
* a scheduler probe process that only sleeps 2 ms at a time: how late an idle process
  gets a CPU on this machine is the floor under every latency above.

Phases: "no ingest" (the 1000 vehicles known, nobody publishing), the steady rate
(``--hz``) and the high rate (``--high-hz``). For each: ingest rate and lag, GET /fleet
p50/p95/p99/max per client and inside the GCS, event-loop lag, machine load (load
average, CPU pressure from /proc/pressure/cpu, CPU used by our processes and the rest of
the machine), and the slowest requests taken apart (server time, loop lag, ingest
work, GC, probe lateness during each).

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
import re
import shutil
import socket
import statistics
import sys
import tempfile
import time
from bisect import bisect_left, bisect_right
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
PROBE_S = 0.002
LOOP_PROBE_S = 0.005


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _wait_until(t: float) -> None:
    while time.time() < t:
        time.sleep(0.001)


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
    _wait_until(start)
    c0 = time.process_time()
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
    q.put(("sent", sent, time.process_time() - c0))


def _raw_get(sock: socket.socket, request: bytes, buf: bytearray) -> tuple[int, int]:
    """One keep-alive GET over a plain socket: (status, body length)."""
    sock.sendall(request)
    del buf[:]
    while (h := buf.find(b"\r\n\r\n")) < 0:
        chunk = sock.recv(262144)
        if not chunk:
            raise ConnectionError("server closed the connection")
        buf += chunk
    head = bytes(buf[:h])
    m = re.search(rb"(?i)\r\ncontent-length: *(\d+)", head)
    assert m is not None, head
    n = int(m.group(1))
    got = len(buf) - h - 4
    while got < n:
        chunk = sock.recv(262144)
        if not chunk:
            raise ConnectionError("server closed the connection")
        got += len(chunk)
    return int(head.split(b" ", 2)[1]), n


def floor_server(lsock: socket.socket) -> None:
    """The floor: a process that only answers GET with a canned body of the size the
    request's ``X-Body`` header asks for (blocking socket, no parsing, no framework).
    Exits when its one client hangs up."""
    conn, _ = lsock.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf, bodies = bytearray(), {}
    while True:
        while (h := buf.find(b"\r\n\r\n")) < 0:
            chunk = conn.recv(65536)
            if not chunk:
                conn.close()
                return
            buf += chunk
        m = re.search(rb"(?i)\r\nx-body: *(\d+)", bytes(buf[:h]))
        n = int(m.group(1)) if m else 0
        del buf[: h + 4]
        if n not in bodies:
            bodies[n] = (
                b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\n"
                b"content-length: %d\r\n\r\n" % n + b" " * n
            )
        conn.sendall(bodies[n])


def poller(
    port: int, floor_port: int, seconds: float, start: float, interval: float, q: Queue[Any]
) -> None:
    """GET /fleet every ``interval``, taking turns: the GCS with a socket client, the GCS
    with httpx, the floor server with the socket client; for each request
    (wall start, seconds end to end, client CPU seconds, client, sleep overshoot)."""
    import httpx

    rows: list[tuple[float, float, float, str, float]] = []
    request = (
        f"GET /api/v1/fleet HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        f"Authorization: Bearer {TOKEN}\r\nAccept: */*\r\n\r\n"
    ).encode()
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    floor = socket.create_connection(("127.0.0.1", floor_port))
    floor.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf = bytearray()
    with httpx.Client(
        base_url=f"http://127.0.0.1:{port}/api/v1",
        headers={"Authorization": f"Bearer {TOKEN}"},
    ) as c:
        _, body_len = _raw_get(sock, request, buf)  # connect and warm every client
        c.get("/fleet")
        floor_req = (
            f"GET /api/v1/fleet HTTP/1.1\r\nHost: 127.0.0.1:{floor_port}\r\n"
            f"Authorization: Bearer {TOKEN}\r\nAccept: */*\r\nX-Body: {body_len}\r\n\r\n"
        ).encode()
        _raw_get(floor, floor_req, buf)
        _wait_until(start)
        c0 = time.process_time()
        end, k, over = start + seconds, 0, 0.0
        while time.time() < end:
            kind = ("socket", "httpx", "floor")[k % 3]
            w, s, cpu = time.time(), time.perf_counter(), time.thread_time()
            if kind == "socket":
                status, n = _raw_get(sock, request, buf)
            elif kind == "floor":
                status, n = _raw_get(floor, floor_req, buf)
            else:
                r = c.get("/fleet")
                status, n = r.status_code, len(r.content)
            dt = time.perf_counter() - s
            rows.append((w, dt, time.thread_time() - cpu, kind, over))
            assert status == 200, status
            if kind != "floor":
                body_len = max(body_len, n)
            k += 1
            s = time.perf_counter()
            time.sleep(interval)
            over = time.perf_counter() - s - interval
        n_vehicles = len(c.get("/fleet").json())
    sock.close()
    floor.close()
    q.put(("lat", rows, n_vehicles, body_len, time.process_time() - c0))


def probe(seconds: float, start: float, q: Queue[Any]) -> None:
    """Sleep ``PROBE_S`` at a time; record how late each wake-up is (wall, seconds)."""
    rows: list[tuple[float, float]] = []
    _wait_until(start)
    end = time.time() + seconds
    while (w := time.time()) < end:
        s = time.perf_counter()
        time.sleep(PROBE_S)
        rows.append((w, time.perf_counter() - s - PROBE_S))
    q.put(("probe", rows))


def hog(stop: Any) -> None:
    """Busy loop until ``stop`` is set: stands in for the other work on a shared machine."""
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def uploader(port: int, data: bytes, q: Queue[Any]) -> None:
    import httpx

    with httpx.Client(headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        s = time.perf_counter()
        r = c.post(f"http://127.0.0.1:{port}/api/v1/shows", content=data, timeout=600)
        q.put(("upload", time.perf_counter() - s, r.status_code))


# -- what runs inside the GCS process ------------------------------------------------------
class _Watch:
    """Wall-stamped records from inside the GCS: GC pauses, loop lag, ingest reads, requests."""

    def __init__(self) -> None:
        self.gc: list[tuple[float, int, float]] = []  # (wall start, generation, seconds)
        self.lag: list[tuple[float, float]] = []  # (wall woken, seconds late)
        self.ingest: list[tuple[float, float, int]] = []  # (wall start, seconds, bytes)
        self.requests: list[tuple[float, float]] = []  # (wall start, seconds in the app)
        self.builds: list[tuple[float, float]] = []  # (wall start, seconds) fleet body rebuilds
        self._gc_t = (0.0, 0.0)
        gc.callbacks.append(self._gc_cb)

    def clear(self) -> None:
        self.gc, self.lag, self.ingest, self.requests, self.builds = [], [], [], [], []

    def _gc_cb(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._gc_t = (time.time(), time.perf_counter())
        else:
            w, p = self._gc_t
            self.gc.append((w, info["generation"], time.perf_counter() - p))

    async def loop_lag(self) -> None:
        while True:
            s = time.perf_counter()
            await asyncio.sleep(LOOP_PROBE_S)
            self.lag.append((time.time(), time.perf_counter() - s - LOOP_PROBE_S))

    def wrap_ingest(self, tin: Any) -> None:
        """Time every socket read of the telemetry connection (parse + validate + fold)."""
        name = "buffer_updated" if isinstance(tin, asyncio.BufferedProtocol) else "data_received"
        inner = getattr(tin, name)

        def received(data: Any) -> None:
            w, s = time.time(), time.perf_counter()
            inner(data)
            n = data if isinstance(data, int) else len(data)
            self.ingest.append((w, time.perf_counter() - s, n))

        setattr(tin, name, received)

    def wrap_fleet_json(self, reg: Any) -> None:
        """Time every rebuild of the cached GET /fleet body: the loop-blocking time (the
        sum of its slices where it is built in slices)."""
        if hasattr(reg, "rebuild_json_steps"):
            inner_steps = reg.rebuild_json_steps

            def steps(*args: Any) -> Any:
                w, busy, gen = time.time(), 0.0, inner_steps(*args)
                while True:
                    s = time.perf_counter()
                    try:
                        next(gen)
                    except StopIteration:
                        self.builds.append((w, busy + time.perf_counter() - s))
                        return
                    busy += time.perf_counter() - s
                    yield

            reg.rebuild_json_steps = steps
            return
        inner = reg.fleet_json

        def fleet_json() -> bytes:
            old, w, s = reg._json, time.time(), time.perf_counter()
            body: bytes = inner()
            if body is not old:
                self.builds.append((w, time.perf_counter() - s))
            return body

        reg.fleet_json = fleet_json


class _Timed:
    """ASGI wrapper: time spent in the GCS per GET /fleet (app called -> body sent)."""

    def __init__(self, app: Any, watch: _Watch) -> None:
        self.app = app
        self.watch = watch

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["path"] != "/api/v1/fleet":
            await self.app(scope, receive, send)
            return
        w, s = time.time(), time.perf_counter()
        await self.app(scope, receive, send)
        self.watch.requests.append((w, time.perf_counter() - s))


# -- machine load ----------------------------------------------------------------------------
def _psi_some_us() -> float | None:
    """Microseconds some task waited for a CPU (Linux PSI), None where the kernel has none."""
    try:
        line = Path("/proc/pressure/cpu").read_text().splitlines()[0]
    except (OSError, IndexError):
        return None
    return float(line.rsplit("total=", 1)[1])


def _cpu_busy_s() -> float:
    """CPU seconds the whole machine spent busy (all cores, /proc/stat)."""
    f = [float(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = f[3] + (f[4] if len(f) > 4 else 0.0)
    return (sum(f[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _proc_cpu_s(pid: int) -> float:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (float(f[11]) + float(f[12])) / os.sysconf("SC_CLK_TCK")


class _Load:
    def __init__(self, broker_pid: int, hogs: list[int]) -> None:
        self.broker_pid, self.hogs = broker_pid, hogs
        self.hogs0 = sum(_proc_cpu_s(p) for p in hogs)
        self.la0 = os.getloadavg()
        self.psi0, self.busy0 = _psi_some_us(), _cpu_busy_s()
        self.gcs0, self.mosq0 = time.process_time(), _proc_cpu_s(broker_pid)
        self.t0 = time.perf_counter()

    def done(self) -> dict[str, Any]:
        dt = time.perf_counter() - self.t0
        psi = _psi_some_us()
        return {
            "la": (self.la0, os.getloadavg()),
            "psi": None if psi is None or self.psi0 is None else (psi - self.psi0) / 1e6 / dt,
            "busy": (_cpu_busy_s() - self.busy0) / dt,
            "gcs": (time.process_time() - self.gcs0) / dt,
            "mosq": (_proc_cpu_s(self.broker_pid) - self.mosq0) / dt,
            "hogs": (sum(_proc_cpu_s(p) for p in self.hogs) - self.hogs0) / dt,
            "dt": dt,
        }


# -- statistics ---------------------------------------------------------------------------------
def _pct(xs: list[float], p: float) -> float:
    """Nearest-rank percentile (p in 0..1); 0.0 for no samples."""
    if not xs:
        return 0.0
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, int(len(xs) * p + 0.999999) - 1))]


def _dist(xs: list[float]) -> str:
    ms = [x * 1e3 for x in xs]
    return (
        f"n={len(xs)} p50 {_pct(ms, 0.5):.1f}  p95 {_pct(ms, 0.95):.1f}  "
        f"p99 {_pct(ms, 0.99):.1f}  max {max(ms, default=0.0):.1f} ms"
    )


def _window(rows: list[Any], t0: float, t1: float) -> list[Any]:
    """Rows (sorted by wall time, their first field) that start in [t0, t1]."""
    keys = [r[0] for r in rows]
    return rows[bisect_left(keys, t0) : bisect_right(keys, t1)]


# -- one phase ------------------------------------------------------------------------------------
async def _phase(
    watch: _Watch,
    svc: Any,
    port: int,
    http_port: int,
    broker_pid: int,
    a: argparse.Namespace,
    hz: float,
    name: str,
) -> dict[str, Any]:
    ctx = mp.get_context("fork")
    q: Queue[Any] = ctx.Queue()
    ids = list(range(1, a.vehicles + 1))
    start = time.time() + 1.0
    procs = []
    if hz > 0:
        procs = [
            ctx.Process(target=publisher, args=(port, ids[i : i + 500], hz, a.seconds, start, q))
            for i in range(0, a.vehicles, 500)
        ]
    lsock = socket.create_server(("127.0.0.1", 0))
    floor = ctx.Process(target=floor_server, args=(lsock,))
    floor.start()
    floor_port = lsock.getsockname()[1]
    procs.append(
        ctx.Process(
            target=poller, args=(http_port, floor_port, a.seconds, start, a.poll_ms / 1e3, q)
        )
    )
    procs.append(ctx.Process(target=probe, args=(a.seconds, start, q)))
    for p in procs:
        p.start()
    reg = svc.registry
    await asyncio.sleep(max(0.0, start - time.time() - 0.2))  # count from before the first
    watch.clear()
    load = _Load(broker_pid, a.hog_pids)
    n0, t0 = reg.ingested, time.perf_counter()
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
    out: dict[str, Any] = {"name": name, "hz": hz, "ingested": reg.ingested - n0}
    out["load"] = load.done()
    out["lags"], out["all_lags"] = lags, all_lags
    out["watch"] = {
        k: list(getattr(watch, k)) for k in ("gc", "lag", "ingest", "requests", "builds")
    }
    sent, pub_cpu = 0, 0.0
    for _ in procs:
        msg = await asyncio.to_thread(q.get, True, 60)
        if msg[0] == "sent":
            sent, pub_cpu = sent + msg[1], pub_cpu + msg[2]
        elif msg[0] == "lat":
            out["rows"], out["n_vehicles"], out["body"], out["poll_cpu"] = msg[1:]
        else:
            out["probe"] = msg[1]
    for p in [*procs, floor]:
        await asyncio.to_thread(p.join)
    lsock.close()
    out["sent"], out["pub_cpu"] = sent, pub_cpu / a.seconds
    return out


def _explain(r: dict[str, Any], top: int) -> None:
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
        srv = [d for s, d in _window(reqs, t - 0.001, t1)]
        lag_in = [x for _, x in _window(lag, t, t1 + LOOP_PROBE_S)]
        ing_in = _window(ing, t - 0.05, t1)
        gc_in = [d for s, _, d in _window(gcs, t - 0.05, t1) if s + d > t]
        prb_in = [x for _, x in _window(prb, t - PROBE_S, t1)]
        b_in = [d for _, d in _window(builds, t - 0.01, t1)]
        ing_ms = [x * 1e3 for _, x, _ in ing_in]
        print(
            f"      {dt * 1e3:5.1f} ms {kind:6s} (client CPU {cpu * 1e3:.1f}) / "
            f"{(max(srv) * 1e3 if srv else float('nan')):5.1f} ms / "
            f"lag {max(lag_in, default=0) * 1e3:4.1f}, ingest {len(ing_in)} reads "
            f"{sum(ing_ms):4.1f} ms (max {max(ing_ms, default=0):.1f}), "
            f"GC {sum(gc_in) * 1e3:.1f}, build {sum(b_in) * 1e3:.1f}, "
            f"probe {max(prb_in, default=0) * 1e3:.1f} ms"
        )


def _ours(r: dict[str, Any], a: argparse.Namespace) -> float:
    """Cores this benchmark's processes used in a phase (GCS, publishers, broker, poller,
    hogs); the machine's busy cores minus this is the other work on the machine."""
    ld = r["load"]
    return float(ld["gcs"] + r["pub_cpu"] + ld["mosq"] + r["poll_cpu"] / a.seconds + ld["hogs"])


def _report(r: dict[str, Any], a: argparse.Namespace) -> None:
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
    ours = _ours(r, a)
    print(
        f"  machine: load average {ld['la'][0][0]:.2f} -> {ld['la'][1][0]:.2f}, "
        f"CPU busy {ld['busy']:.2f} of {os.cpu_count()} cores (ours ~{ours:.2f}, "
        f"others ~{max(0.0, ld['busy'] - ours):.2f}), some task waiting for a CPU {psi} of the time"
    )
    lags = r["lags"]
    if lags and r["hz"]:
        first, last = lags[0], lags[-1]
        print(
            f"  lag (receive - agent t): median {statistics.median(r['all_lags']) * 1e3:.1f} ms, "
            f"p99 {_pct(r['all_lags'], 0.99) * 1e3:.1f} ms; median first 0.5 s "
            f"{first[1] * 1e3:.1f} ms -> last 0.5 s {last[1] * 1e3:.1f} ms "
            f"({'no growing lag' if last[1] < max(0.1, 2 * first[1]) else 'LAG GROWS'})"
        )
    rows = r["rows"]
    print(
        f"  GET /fleet ({r['n_vehicles']} vehicles, {r['body'] / 1e3:.0f} kB, every "
        f"{a.poll_ms:g} ms, keep-alive TCP), end to end:"
    )
    for kind, what in (("socket", "GCS, socket client"), ("httpx", "GCS, httpx client")):
        print(f"    {what:18s} {_dist([dt for _, dt, _, k, _ in rows if k == kind])}")
    print(f"    {'GCS, both':18s} {_dist([dt for _, dt, _, k, _ in rows if k != 'floor'])}")
    floor = [dt for _, dt, _, k, _ in rows if k == "floor"]
    print(f"    {'floor server':18s} {_dist(floor)}  (same bytes from a bare socket process)")
    print(f"    inside the GCS (ASGI) {_dist([d for _, d in w['requests']])}")
    lag = _dist([x for _, x in w["lag"]])
    print(f"  GCS event-loop lag ({LOOP_PROBE_S * 1e3:g} ms sleep, how late it wakes) {lag}")
    print(f"  poller's own sleeps woke late by {_dist([o for *_, o in rows[1:]])}")
    ing = w["ingest"]
    if ing:
        print(
            f"  telemetry socket reads: {len(ing) / a.seconds:.0f}/s, "
            f"{statistics.mean(b for _, _, b in ing) / 1e3:.1f} kB mean, "
            f"max {max(b for _, _, b in ing) / 1e3:.0f} kB; time per read "
            f"{_dist([d for _, d, _ in ing])}"
        )
    pauses = w["gc"]
    gens = []
    for g in (0, 1, 2):
        ds = [d for _, gg, d in pauses if gg == g]
        gens.append(f"gen{g} {len(ds)} x max {max(ds, default=0) * 1e3:.1f} ms")
    print(f"  GC in the GCS: {', '.join(gens)}; {sum(d for *_, d in pauses) * 1e3:.0f} ms in all")
    b = w["builds"]
    print(f"  GET /fleet body rebuilds: {len(b) / a.seconds:.1f}/s, {_dist([d for _, d in b])}")
    print(
        f"  scheduler probe (idle process, {PROBE_S * 1e3:g} ms sleeps), late by "
        f"{_dist([x for _, x in r['probe']])}"
    )
    _explain(r, a.top)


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
    watch = _Watch()
    server = uvicorn.Server(
        uvicorn.Config(
            _Timed(app, watch), lifespan="on", host="127.0.0.1", port=http_port, log_level="warning"
        )
    )
    serve = asyncio.create_task(server.serve())
    lag_task: asyncio.Task[None] | None = None
    stop = mp.get_context("fork").Event()
    try:
        while not server.started:  # noqa: ASYNC110 (uvicorn exposes a flag, not an event)
            await asyncio.sleep(0.05)
        svc = app.state.gcs
        await asyncio.wait_for(svc.link.connected.wait(), 10)
        watch.wrap_ingest(svc.link.telemetry_in)
        watch.wrap_fleet_json(svc.registry)
        lag_task = asyncio.create_task(watch.loop_lag())
        ctx = mp.get_context("fork")
        hogs = [ctx.Process(target=hog, args=(stop,), daemon=True) for _ in range(a.hog)]
        for h in hogs:
            h.start()
        a.hog_pids = [h.pid for h in hogs]
        if hogs:
            print(f"{len(hogs)} CPU hog processes running (busy loops standing in for other work)")
        load = os.getloadavg()
        print(
            f"machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} "
            f"{load[2]:.2f}; Python {sys.version.split()[0]}, uvicorn {uvicorn.__version__}"
        )
        print(f"GCS: uvicorn + MQTT link in pid {os.getpid()}; Mosquitto :{port}")
        # warm-up: every vehicle seen once, so the no-ingest phase serves a full fleet
        warm = argparse.Namespace(**{**vars(a), "seconds": 1.0})
        await _phase(watch, svc, port, http_port, broker.pid, warm, a.hz, "warm-up")
        phases = [
            _report_and_keep(
                await _phase(watch, svc, port, http_port, broker.pid, a, 0.0, "no ingest"), a
            ),
            _report_and_keep(
                await _phase(watch, svc, port, http_port, broker.pid, a, a.hz, "steady"), a
            ),
            _report_and_keep(
                await _phase(watch, svc, port, http_port, broker.pid, a, a.high_hz, "high"), a
            ),
        ]
        idle, steady, high = phases
        up = None
        if not a.no_upload:
            from shared.show.generate import generate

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
                f"\nupload+validate 1000-drone grid show ({len(data) / 1e6:.1f} MB): "
                f"{up[0]:.2f} s -> {up[1]} (GCS CPU {up[3]:.2f} s)"
            )
        print("\ntargets:")
        print(
            f"  steady {a.vehicles} x {a.hz:g} Hz: "
            f"{steady['ingested'] / a.seconds:,.0f} of {a.vehicles * a.hz:,.0f} msg/s, "
            f"lag median {statistics.median(steady['all_lags']) * 1e3:.0f} ms "
            f"(first {steady['lags'][0][1] * 1e3:.0f} -> last {steady['lags'][-1][1] * 1e3:.0f} ms)"
        )
        for kind in ("socket", "httpx", "floor"):
            p99s = [
                _pct([dt for _, dt, _, k, _ in r["rows"] if k == kind], 0.99) * 1e3
                for r in (idle, steady)
            ]
            verdict = (
                "(the machine's floor)"
                if kind == "floor"
                else (f"(target < 50): {'ok' if p99s[1] < 50 else 'MISSED'}")
            )
            print(
                f"  GET /fleet p99 ({kind}) {p99s[1]:.1f} ms under the steady load, "
                f"{p99s[0]:.1f} ms without {verdict}"
            )
        psi = steady["load"]["psi"]
        print(
            f"    steady phase: load average {steady['load']['la'][1][0]:.2f}, CPU pressure "
            f"{'n/a' if psi is None else f'{psi:.0%}'}, others ~"
            f"{max(0.0, steady['load']['busy'] - _ours(steady, a)):.2f} cores of other work"
        )
        rate = high["ingested"] / a.seconds
        hl = high["load"]
        print(
            f"  ingest {rate:,.0f} msg/s at {a.vehicles * a.high_hz:,.0f} offered "
            f"(target >= 10,000): {'ok' if rate >= 10_000 else 'MISSED'}; "
            f"GCS CPU {hl['gcs']:.0%} -> capacity ~"
            f"{high['ingested'] / max(1e-9, hl['gcs'] * hl['dt']):,.0f} msg/s per core"
        )
        if up is not None:
            print(f"  upload+validate 1000-drone show: {up[0]:.2f} s")
        load = os.getloadavg()
        print(f"machine load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    finally:
        stop.set()
        if lag_task is not None:
            lag_task.cancel()
        server.should_exit = True
        with contextlib.suppress(Exception):
            await asyncio.wait_for(serve, 10)
        broker.terminate()
        await broker.wait()


def _report_and_keep(r: dict[str, Any], a: argparse.Namespace) -> dict[str, Any]:
    _report(r, a)
    return r


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--hz", type=float, default=5.0)
    ap.add_argument("--high-hz", type=float, default=12.0, help="rate of the >= 10k msg/s run")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each phase")
    ap.add_argument("--poll-ms", type=float, default=25.0, help="GET /fleet interval")
    ap.add_argument("--top", type=int, default=5, help="slowest requests to take apart")
    ap.add_argument(
        "--hog", type=int, default=0, help="busy-loop processes to run beside (a shared machine)"
    )
    ap.add_argument("--no-upload", action="store_true")
    asyncio.run(main(ap.parse_args()))
