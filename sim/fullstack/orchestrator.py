"""Fly one show with every real part in the loop and score it (``run_wire``).

Order of events: broker (+ GCS) up → SITL and agent workers spawned → agents bound,
peer table handed out → show uploaded (REST) → loaded (MQTT, acked) → every vehicle
ready (GET /fleet) → start at a synchronised UTC time → faults on schedule → every
vehicle landed and disarmed → children stopped → report. Cancelling (Ctrl-C) while
flying sends ``POST /fleet/land`` and waits for the fleet to be down before stopping.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared.errors import ConfigError, Refusal
from shared.show.evaluate import CompiledShow, compile_show
from shared.show.model import Show
from sim.fullstack.collect import collect
from sim.fullstack.config import WireConfig, default_workers, show_params
from sim.fullstack.faults import check_fault_times, check_one_per_sysid
from sim.fullstack.fleet_link import broker, ephemeral_fleet
from sim.fullstack.gcs_host import GcsHost
from sim.fullstack.procs import Child, ChildError
from sim.fullstack.record import Scored
from sim.fullstack.summary import FullStackReport

if TYPE_CHECKING:
    from sim.rehearsal import RehearsalResult

__all__ = ["WireError", "run_wire"]


class WireError(Refusal):
    """The stack refused the full-stack rehearsal at run time (what failed, where, why):
    the GCS rejected the show, an agent did not acknowledge it, the start call failed."""


class _Run:
    def __init__(self, show: Show, text: bytes, cfg: WireConfig, work: Path) -> None:
        self.show = show
        self.text = text
        self.cfg = cfg
        self.work = work
        self.cs: CompiledShow = compile_show(show)
        self.n = self.cs.n
        self.events: list[dict[str, Any]] = []
        self.faults: list[dict[str, Any]] = []
        self.start_utc: float | None = None
        self.t_load_post = self.t_start_post = 0.0
        self.rest_ms: dict[str, float] = {}
        self.sitl: Child | None = None
        self.worker_of: dict[int, Child] = {}
        self.interrupted = False
        self.interrupted_utc: float | None = None  # UTC [s] of the Ctrl-C: the scoring ends there
        self.refused: dict[str, Any] | None = None
        self.gcs_down_s = 0.0

    def say(self, msg: str) -> None:
        self.events.append({"utc": time.time(), "msg": msg})
        if self.cfg.progress is not None:
            self.cfg.progress(msg)


async def run_wire(
    show: Show,
    text: bytes,
    cfg: WireConfig | None = None,
    results: dict[str, RehearsalResult] | None = None,
) -> FullStackReport:
    """Rehearse ``show`` (``text``: the file as uploaded) through the whole stack and
    return its report.

    ``results``, when given, receives the recordings the plot draws: ``"wire"`` (the
    flown paths from the SITL's true states, show frame, 0..duration) and ``"fast"``
    (the fast rehearsal of the same show and seed)."""
    cfg = cfg or WireConfig()
    if cfg.speedup != 1.0:
        raise ConfigError(
            "--speedup other than 1 is not supported with --wire",
            where=f"--speedup {cfg.speedup}",
            why="the agent's control loop sleeps in wall time (companion/agent.py has no "
            "injectable sleep), so a faster SITL clock would break its timing and clock checks",
        )
    if cfg.api not in ("pymavlink", "mavsdk"):
        raise ConfigError("bad --api", where=cfg.api, why="pymavlink or mavsdk")
    if not 0.0 <= cfg.loss < 1.0:
        raise ConfigError("bad --loss", where=str(cfg.loss), why="0 ≤ P < 1")
    for k in cfg.kills:
        if k.sysid > show.drones:
            raise ConfigError("bad --kill-agent", where=str(k.sysid), why=f"1..{show.drones}")
    check_fault_times(cfg.kills, cfg.restart_gcs_s, float(show.duration))
    check_one_per_sysid(cfg.kills, cfg.clock_offsets_ms)
    for s, _ in cfg.clock_offsets_ms:
        if s > show.drones:
            raise ConfigError("bad --clock-offset", where=str(s), why=f"1..{show.drones}")
    with contextlib.ExitStack() as stack:
        if cfg.workdir is None:
            work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="skyform-wire-")))
        else:
            work = cfg.workdir
            work.mkdir(parents=True, exist_ok=True)
        scored = await _fly(_Run(show, text, cfg, work))
    if results is not None:
        results.update(scored.recordings)
    return scored.report


async def _fly(run: _Run) -> Scored:
    cfg, n = run.cfg, run.n
    wall0 = time.monotonic()
    cpu0 = time.process_time()
    # The SITL's frame is north-aligned (its NED is what an autopilot's is): a show whose
    # x axis is turned (origin.heading_deg) has its homes turned into it.
    homes = run.cs.axes.to_north(run.cs.homes)
    homes[:, 2] = 0.0
    n_workers = min(cfg.workers or default_workers(n), n)
    groups = [list(range(1 + w, n + 1, n_workers)) for w in range(n_workers)]
    async with contextlib.AsyncExitStack() as stack:
        fleet, creds = ephemeral_fleet(n)
        url, broker_child = await stack.enter_async_context(broker(run.cfg.mqtt, fleet))
        ours = cfg.mqtt in ("embedded", "process")  # else the URL's login, for every agent
        gcs = GcsHost(run.work / "gcs.sqlite", url, n, fleet=fleet)
        run.say(f"GCS up (broker {cfg.mqtt} on port {url.port})")
        sitl = await stack.enter_async_context(Child("sim.fullstack.sitl_worker", "sitl"))
        workers = [
            await stack.enter_async_context(Child("sim.fullstack.agent_worker", f"agents-{w}"))
            for w in range(n_workers)
        ]
        await gcs.start()
        stack.push_async_callback(gcs.stop)
        from sim.fullstack.scoring import footprint

        await sitl.send(
            {
                "config": {
                    "homes": homes.tolist(),
                    # where the show is on the globe, as `skyform sim --show`: the agents'
                    # pre-flight places each vehicle's fix through the show's origin
                    "origin": None
                    if (o := run.show.origin) is None
                    else [o.lat, o.lon, o.alt_amsl],
                    "flavour": cfg.flavour,
                    "wind": cfg.wind,
                    "seed": cfg.seed,
                    "sensor": cfg.sensor,
                    "bounds": footprint(run.cs),
                    "speedup": cfg.speedup,
                    "params": {**show_params(run.show, cfg.flavour), **cfg.sitl_params},
                    "record_hz": cfg.record_hz,
                    "tick_hz": cfg.sitl_hz,
                }
            }
        )
        up = await sitl.expect("ports", 60)
        ports = up["ports"]
        sitl_cpu0 = float(up["cpu_s"])
        run.say(f"SITL up: {n} vehicles")
        offsets = dict(cfg.clock_offsets_ms)
        for wi, (w, group) in enumerate(zip(workers, groups, strict=True)):
            await w.send(
                {
                    "config": {
                        "mqtt": [url.host, url.port],
                        "username": url.username,
                        "password": url.password,
                        "rate": cfg.rate,
                        "loss": cfg.loss,
                        "seed": cfg.seed,
                        "sensor": cfg.sensor,
                        "api": cfg.api,
                        "log_dir": str(cfg.log_dir) if cfg.log_dir is not None else None,
                        "agents": [
                            {
                                "sysid": s,
                                "port": ports[s - 1],
                                "clock_offset_ms": offsets.get(s, 0),
                                "key": creds[s].key,
                                **(
                                    {"username": creds[s].username, "password": creds[s].password}
                                    if ours
                                    else {}
                                ),
                                "phase": _phase(i, len(group), wi, n_workers),
                            }
                            for i, s in enumerate(group)
                        ],
                    }
                }
            )
            for s in group:
                run.worker_of[s] = w
        bound: dict[str, int] = {}
        for w in workers:
            bound.update(await w.expect("bound", 60))
        peers = {str(s): [s, int(bound[str(s)])] for s in range(1, n + 1)}
        for w in workers:
            await w.send({"peers": peers})
        workers_cpu0 = [float((await w.expect("running", 30))["cpu_s"]) for w in workers]
        run.say(f"{n} agents running in {n_workers} worker processes")
        run.sitl = sitl
        cpu_fly0 = time.process_time()
        wall_fly0 = time.monotonic()
        try:
            await _upload_load_start(run, gcs)
            if run.start_utc is not None:
                await _flight(run, gcs, workers)
        except asyncio.CancelledError:
            task = asyncio.current_task()
            if task is not None:
                task.uncancel()
            run.interrupted = True
            run.interrupted_utc = time.time()
            run.say("interrupted: landing every vehicle")
            await _land_all(run, gcs)
        cpu_main = time.process_time() - cpu_fly0
        wall_fly = time.monotonic() - wall_fly0
        track_path = run.work / "track.npz"
        await sitl.send({"stop": {"out": str(track_path)}})
        sitl_stats = await sitl.expect("stopped", 60)
        # All workers stop at once: each may wait (bounded) for its agents' clean-up,
        # and one after the other those waits added up under load.
        for w in workers:
            await w.send({"stop": True})
        worker_stats = list(await asyncio.gather(*(w.expect("stats", 60) for w in workers)))
        run.say("vehicles and agents stopped")
    broker_cpu = broker_child.cpu_s if broker_child else None
    return collect(
        run,
        track_path,
        sitl_stats,
        worker_stats,
        cpu={
            "main_s": cpu_main,
            "broker_s": broker_cpu,
            "setup_main_s": cpu_fly0 - cpu0,
            "sitl0_s": sitl_cpu0,
            "workers0_s": workers_cpu0,
        },
        wall={"total_s": time.monotonic() - wall0, "flight_s": wall_fly},
    )


def _phase(i: int, m: int, w: int, n_workers: int) -> float:
    """Control-tick phase (0..1 of a period) of agent ``i`` of the ``m`` in worker ``w``:
    evenly spread within a worker (its agents share one event loop, and ticks that fall
    on the same instant queue behind each other), the workers interleaved."""
    return (i + w / n_workers) / m


async def _upload_load_start(run: _Run, gcs: GcsHost) -> None:
    c = gcs.http
    t0 = time.time()
    r = await c.post("/shows", content=run.text, params={"filename": "show.json"})
    run.rest_ms["upload"] = (time.time() - t0) * 1e3
    if r.status_code != 201:
        raise WireError("the GCS rejected the show", where="POST /shows", why=r.text[:500])
    show_id = r.json()["id"]
    run.show_id = show_id  # type: ignore[attr-defined]
    assignment = {str(k): k for k in range(1, run.n + 1)}
    await _wait_online(run, gcs)
    run.t_load_post = time.time()
    r = await c.post(f"/shows/{show_id}/load", json={"assignment": assignment})
    run.rest_ms["load"] = (time.time() - run.t_load_post) * 1e3
    if r.status_code != 200 or not r.json()["delivery"]["complete"]:
        tails = {w.name: w.stderr_tail[-4:] for w in set(run.worker_of.values())}
        raise WireError(
            "load not acknowledged by every agent",
            where="POST load",
            why=f"{r.text[:500]}; agent workers said {json.dumps(tails)[:1500]}",
        )
    run.say(f"show {show_id} uploaded and loaded on {run.n} vehicles")
    await _wait_ready(run, gcs, show_id)
    run.t_start_post = time.time()
    r = await c.post(f"/shows/{show_id}/start", json={"in_s": run.cfg.lead_s})
    run.rest_ms["start"] = (time.time() - run.t_start_post) * 1e3
    if r.status_code == 409:
        run.refused = r.json().get("detail")
        run.say(f"start refused by the GCS: {json.dumps(run.refused)}")
        return
    if r.status_code != 200:
        raise WireError("start failed", where="POST start", why=r.text[:500])
    run.start_utc = float(r.json()["start_at"])
    run.say(f"start at UTC {run.start_utc:.3f} (in {run.cfg.lead_s:.0f} s)")


def ready_timeout_s(n: int) -> float:
    """How long to wait for every vehicle to report ready: 30 s plus 1 s per 4 drones
    (a large fleet's agents start their links and first SYSTEM_TIME under full load)."""
    return 30.0 + n / 4.0


async def _wait_online(run: _Run, gcs: GcsHost) -> None:
    """Until GET /fleet shows every agent online (connected to the broker, reporting):
    a load sent before an agent has subscribed is only caught by the GCS's re-sends."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    online = 0
    while loop.time() < t0 + ready_timeout_s(run.n):
        fleet = (await gcs.http.get("/fleet")).json()
        online = sum(1 for v in fleet if v["online"])
        if online >= run.n:
            run.say(f"every agent online after {loop.time() - t0:.1f} s")
            return
        await asyncio.sleep(0.25)
    run.say(f"only {online} of {run.n} agents online after {loop.time() - t0:.0f} s")


async def _wait_ready(run: _Run, gcs: GcsHost, show_id: str) -> None:
    """Until GET /fleet shows every vehicle loaded, past its pre-flight (the autopilot's
    position included: its EKF converges a few seconds after boot) and with a clock offset
    (or the timeout)."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    end = t0 + ready_timeout_s(run.n)
    while loop.time() < end:
        fleet = (await gcs.http.get("/fleet")).json()
        ok = [
            v
            for v in fleet
            if v["show_id"] == show_id
            and v["clock_offset_ms"] is not None
            and v["online"]
            and v.get("preflight_ok", True)
        ]
        if len(ok) >= run.n:
            run.say(f"every vehicle ready after {loop.time() - t0:.1f} s")
            return
        await asyncio.sleep(0.25)
    run.say(f"only {len(ok)} of {run.n} vehicles ready after {loop.time() - t0:.0f} s")


def _down(run: _Run) -> bool:
    if run.sitl is not None and not run.sitl.alive:
        raise ChildError(f"the SITL died: {run.sitl.stderr_tail[-3:]}")
    st = run.sitl.status if run.sitl is not None else {}
    return bool(st) and not any(st["armed"]) and max(st["z"]) < 0.3


async def _flight(run: _Run, gcs: GcsHost, workers: list[Child]) -> None:
    cfg = run.cfg
    assert run.start_utc is not None
    sched: list[tuple[float, str, Any]] = [(run.start_utc + k.at_s, "kill", k) for k in cfg.kills]
    if cfg.restart_gcs_s is not None:
        sched.append((run.start_utc + cfg.restart_gcs_s, "restart", None))
    sched.sort(key=lambda e: e[0])
    end = run.start_utc + float(run.show.duration)
    deadline = end + cfg.land_timeout_s
    background: list[asyncio.Task[None]] = []
    try:
        await _flight_loop(run, gcs, workers, sched, end, deadline, background)
        await asyncio.gather(*background)  # each bounded by its own timeout
    finally:
        for t in background:
            t.cancel()


async def _flight_loop(
    run: _Run,
    gcs: GcsHost,
    workers: list[Child],
    sched: list[tuple[float, str, Any]],
    end: float,
    deadline: float,
    background: list[asyncio.Task[None]],
) -> None:
    cfg = run.cfg
    assert run.start_utc is not None
    said_show = False
    while True:
        now = time.time()
        while sched and sched[0][0] <= now:
            _, kind, arg = sched.pop(0)
            if kind == "kill":
                await run.worker_of[arg.sysid].send({"kill": arg.sysid})
                for w in workers:
                    await w.send({"peer_killed": arg.sysid})
                run.faults.append(
                    {"kind": "kill-agent", "sysid": arg.sysid, "at_s": now - run.start_utc}
                )
                run.say(f"fault: agent {arg.sysid} killed at t={now - run.start_utc:.1f} s")
            else:
                t0 = time.monotonic()
                await gcs.stop()
                await asyncio.sleep(0.5)
                await gcs.start()
                down = time.monotonic() - t0
                run.gcs_down_s += down
                fault = {
                    "kind": "restart-gcs",
                    "at_s": now - run.start_utc,
                    "down_s": round(down, 2),
                }
                run.faults.append(fault)
                run.say(
                    f"fault: GCS restarted at t={now - run.start_utc:.1f} s ({down:.1f} s down)"
                )
                # In the background: the flight loop keeps the schedule (faults, the
                # landing check) while the GCS finds the fleet again.
                background.append(asyncio.create_task(_rediscover(run, gcs, fault)))
        if not said_show and now >= run.start_utc:
            said_show = True
            run.say("show started")
        if now > end and _down(run):
            run.say("every vehicle landed and disarmed")
            return
        if now > deadline:
            run.say(f"not every vehicle down {cfg.land_timeout_s:.0f} s after the show's end")
            return
        await asyncio.sleep(0.1)


def killed_so_far(run: _Run) -> int:
    return sum(1 for f in run.faults if f["kind"] == "kill-agent")


async def _rediscover(
    run: _Run, gcs: GcsHost, fault: dict[str, Any], timeout_s: float = 15.0
) -> None:
    """After a restart: the GCS reads the show back from its database and sees every
    agent still running (the killed ones never come back: run.n − killed) reconnected
    over MQTT, online, on that show. Fills in ``fault``; ``found_after_s`` is None when
    it timed out."""
    show_id = getattr(run, "show_id", None)
    t0 = time.monotonic()
    found: list[int] = []
    show_found = done = False
    while time.monotonic() - t0 < timeout_s:
        with contextlib.suppress(Exception):
            show_found = (await gcs.http.get(f"/shows/{show_id}")).status_code == 200
            fleet = (await gcs.http.get("/fleet")).json()
            found = [v["sysid"] for v in fleet if v["online"] and v["show_id"] == show_id]
            if show_found and len(found) >= run.n - killed_so_far(run):
                done = True
                break
        await asyncio.sleep(0.2)
    fault.update(
        {
            "show_found": show_found,
            "vehicles_found": len(found),
            "vehicles_expected": run.n - killed_so_far(run),
            "found_after_s": round(time.monotonic() - t0, 2) if done else None,
        }
    )
    if not done:
        fault["rediscovery_timed_out_s"] = timeout_s
    run.say(
        f"GCS after restart: show found {show_found}, {len(found)} of "
        f"{fault['vehicles_expected']} running vehicles in the show "
        + (f"({fault['found_after_s']} s)" if done else f"(not all within {timeout_s:.0f} s)")
    )


async def _land_all(run: _Run, gcs: GcsHost, timeout_s: float = 45.0) -> None:
    with contextlib.suppress(Exception):
        if gcs.client is not None:
            await asyncio.wait_for(gcs.http.post("/fleet/land"), 10)
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end and not _down(run):  # noqa: ASYNC110  # polls the SITL's status
        await asyncio.sleep(0.2)
    took = timeout_s - (end - loop.time())
    if _down(run):
        run.say(f"every vehicle landed and disarmed ({took:.1f} s after the interrupt)")
    else:
        run.say(f"not every vehicle down {timeout_s:.0f} s after the interrupt")
