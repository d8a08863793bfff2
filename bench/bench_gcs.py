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

from bench.gcs_load import (
    TOKEN,
    floor_server,
    hog,
    poller,
    probe,
    publisher,
    uploader,
)
from bench.gcs_report import LOOP_PROBE_S, ours, pct, report
from gcs.app import create_app
from gcs.broker import free_port
from gcs.settings import BrokerUrl, Settings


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
                pct([dt for _, dt, _, k, _ in r["rows"] if k == kind], 0.99) * 1e3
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
            f"{max(0.0, steady['load']['busy'] - ours(steady, a)):.2f} cores of other work"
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
    report(r, a)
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
