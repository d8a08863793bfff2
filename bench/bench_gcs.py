"""GCS benchmark: telemetry ingest from 1000 simulated vehicles at 5 Hz over a real Mosquitto,
GET /fleet p99 under that load, ingest at full speed, upload+validate of a 1000-drone show.

    .venv/bin/python bench/bench_gcs.py [--vehicles 1000] [--hz 5] [--seconds 10]

Publishers run in separate processes (paho-mqtt, QoS 0, one client per 250 vehicles);
the GCS app (ingest + HTTP via ASGI) runs in this process's event loop.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from subprocess import DEVNULL

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.app import create_app
from gcs.broker import free_port
from gcs.settings import BrokerUrl, Settings
from shared.fleet_protocol import Telemetry, Topics

TOKEN = "bench-token-0000"


def publisher(port: int, sysids: list[int], hz: float, seconds: float, flat_out: bool) -> None:
    import paho.mqtt.client as mqtt

    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"bench-{sysids[0]}")
    c.connect("127.0.0.1", port)
    c.loop_start()
    end = time.time() + seconds
    period = 1.0 / hz
    nxt = time.time()
    while time.time() < end:
        for s in sysids:
            tel = Telemetry(sysid=s, t=time.time(), state="idle", pos=(s, 0.0, 0.0), battery=0.9)
            c.publish(Topics.vehicle(s, "telemetry"), tel.encode(), 0)
        if not flat_out:
            nxt += period
            time.sleep(max(0.0, nxt - time.time()))
    time.sleep(0.5)
    c.loop_stop()
    c.disconnect()


def _spawn(port: int, n: int, hz: float, seconds: float, flat_out: bool) -> list[mp.Process]:
    ids = list(range(1, n + 1))
    chunks = [ids[i : i + 250] for i in range(0, n, 250)]
    procs = [mp.Process(target=publisher, args=(port, ch, hz, seconds, flat_out)) for ch in chunks]
    for p in procs:
        p.start()
    return procs


async def main(a: argparse.Namespace) -> None:
    mosq = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    tmp = Path(tempfile.mkdtemp())
    port = free_port()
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
    app = create_app(settings)
    try:
        async with app.router.lifespan_context(app):
            svc = app.state.gcs
            await asyncio.wait_for(svc.link.connected.wait(), 10)
            async with httpx.AsyncClient(
                transport=httpx.ASGITransport(app=app),
                base_url="http://gcs/api/v1",
                headers={"Authorization": f"Bearer {TOKEN}"},
            ) as client:
                # 1. steady load: N vehicles at hz, GET /fleet latency meanwhile
                procs = _spawn(port, a.vehicles, a.hz, a.seconds, False)
                t0, n0 = time.perf_counter(), svc.registry.ingested
                lat: list[float] = []
                lags: list[float] = []
                end = time.perf_counter() + a.seconds
                while time.perf_counter() < end:
                    s = time.perf_counter()
                    r = await client.get("/fleet")
                    lat.append(time.perf_counter() - s)
                    assert r.status_code == 200
                    now = time.time()
                    lags.extend(now - v["last_seen"] for v in r.json()[:50])
                    await asyncio.sleep(0.05)
                ingested = svc.registry.ingested - n0
                dt = time.perf_counter() - t0
                for p in procs:
                    await asyncio.to_thread(p.join)
                fleet = svc.registry.views()
                tel_lag = [v.last_seen - svc.registry._v[v.sysid].tel.t for v in fleet]
                lat.sort()
                print(f"steady: {a.vehicles} vehicles x {a.hz} Hz for {a.seconds:.0f} s")
                print(f"  ingest {ingested / dt:,.0f} msg/s (offered {a.vehicles * a.hz:,.0f})")
                print(f"  vehicles seen {len(fleet)}")
                print(
                    f"  publish→ingest lag of last samples: median "
                    f"{statistics.median(tel_lag) * 1e3:.1f} ms, max {max(tel_lag) * 1e3:.1f} ms"
                )
                print(
                    f"  GET /fleet ({len(r.json())} vehicles): n={len(lat)} "
                    f"p50 {lat[len(lat) // 2] * 1e3:.1f} ms  p99 "
                    f"{lat[int(len(lat) * 0.99) - 1] * 1e3:.1f} ms  max {lat[-1] * 1e3:.1f} ms"
                )
                # 2. flat out: how many msg/s the GCS can ingest
                n0 = svc.registry.ingested
                procs = _spawn(port, a.vehicles, a.hz, 4.0, True)
                t0 = time.perf_counter()
                await asyncio.sleep(4.0)
                flat = (svc.registry.ingested - n0) / (time.perf_counter() - t0)
                for p in procs:
                    await asyncio.to_thread(p.join)
                print(f"flat out: ingest {flat:,.0f} msg/s")
                # 3. upload + validate a 1000-drone show
                from sim.generate import generate

                data = json.dumps(generate("grid", 1000)).encode()
                s = time.perf_counter()
                r = await client.post("/shows", content=data, timeout=120)
                up = time.perf_counter() - s
                print(
                    f"upload+validate 1000-drone grid show ({len(data) / 1e6:.1f} MB): "
                    f"{up:.2f} s -> {r.status_code}"
                )
    finally:
        broker.terminate()
        await broker.wait()


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--hz", type=float, default=5.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    asyncio.run(main(ap.parse_args()))
