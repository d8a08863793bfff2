"""An agent worker: several companion agents in one process, each with its own MAVLink
link, neighbour UDP socket and MQTT connection to the GCS broker.

Protocol (JSON lines): in ``{"config": {...}}`` → out ``{"bound": {sysid: port}}``;
in ``{"peers": {slot: [sysid, port]}}`` → out ``{"running": true}``;
in ``{"kill": sysid}`` → out ``{"killed": sysid, "utc": t}``;
in ``{"peer_killed": sysid}``: that agent is gone (its neighbours' sends to it are counted apart);
in ``{"stop": true}`` (or stdin closed) → out ``{"stats": {...}}``.
"""

from __future__ import annotations

import asyncio
import gc
import math
import os
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion.agent import Agent, AgentConfig
from companion.autopilot import parse_fc_url
from companion.backends import make_autopilot, open_tlog
from companion.control_log import LoopStats
from companion.ground_link import GroundCommand, LoadShow
from companion.mqtt_link import MqttLink
from companion.neighbours import Peer
from sim.fullstack.faults import LossFilter
from sim.fullstack.stdio import emit, lines


class CountingLoopStats(LoopStats):
    """LoopStats that also counts the ticks and missed deadlines of the flight
    (``flying()`` true: take-off to touchdown); idle ticks on the ground do not count.

    A deadline is missed when its tick starts one period late or more, or never runs:
    a loop more than 5 periods behind skips ahead, and every deadline it skips counts
    as a tick and a miss (before, only the late tick itself counted)."""

    def __init__(self, period_s: float, flying: Callable[[], bool]) -> None:
        super().__init__()
        self.period = period_s
        self.flying = flying
        self.ticks = 0
        self.missed = 0
        self.worst = 0.0
        self.miss_at: list[tuple[float, float]] = []  # (UTC, late s) of the first misses
        self.miss_by_s: dict[int, int] = {}  # every miss, counted per whole UTC second

    def jitter(self, s: float) -> None:
        super().jitter(s)
        if not self.flying():
            return
        self.ticks += 1
        self.worst = max(self.worst, s)
        if s >= self.period:
            self._miss(1)
            if len(self.miss_at) < 10:
                self.miss_at.append((time.time(), s))

    def skip(self, ticks: int) -> None:
        super().skip(ticks)
        if self.flying():
            self.ticks += ticks
            self._miss(ticks)

    def _miss(self, count: int) -> None:
        self.missed += count
        k = int(time.time())
        self.miss_by_s[k] = self.miss_by_s.get(k, 0) + count


class TimedMqttLink(MqttLink):
    """MqttLink that notes when each command reaches the agent (UTC, for latencies)."""

    received: list[tuple[str, str, float]]

    async def commands(self) -> AsyncIterator[GroundCommand]:
        self.received = []
        async for cmd in super().commands():
            self.received.append((type(cmd).__name__, cmd.command_id, time.time()))
            yield cmd


class WireAgent(Agent):
    """An Agent whose received neighbour packets pass a seeded loss filter."""

    loss: LossFilter | None = None
    loss_p: float = 0.0
    loss_rng: np.random.Generator | None = None
    # Killed neighbour sysid → this agent's broadcast count when it was killed: every
    # broadcast after that sent it a datagram no one receives (not a loss).
    seq_at_peer_kill: dict[int, int]

    def peer_killed(self, sysid: int) -> None:
        nl = self.nlink
        if nl is None or sysid == self.cfg.sysid or sysid in self.seq_at_peer_kill:
            return
        if any((p := nl.peers.get(s)) is not None and p.sysid == sysid for s in nl.table.slots):
            self.seq_at_peer_kill[sysid] = nl.seq

    def sent_to_killed(self) -> int:
        nl = self.nlink
        return sum(nl.seq - q for q in self.seq_at_peer_kill.values()) if nl else 0

    def _load(self, cmd: LoadShow) -> None:
        super()._load(cmd)
        nl = self.nlink
        if self.loss_p > 0 and nl is not None and self.loss_rng is not None:
            self.loss = LossFilter(nl.handler, self.loss_p, self.loss_rng)
            nl.handler = self.loss


def build(c: dict[str, Any], a: dict[str, Any]) -> tuple[WireAgent, TimedMqttLink]:
    sysid = int(a["sysid"])
    host, port = c["mqtt"]
    key = a.get("key")
    link = TimedMqttLink(
        sysid,
        host,
        int(port),
        username=a.get("username", c.get("username")),
        password=a.get("password", c.get("password")),
        key=bytes.fromhex(key) if key else None,
    )
    off = float(a.get("clock_offset_ms", 0.0)) / 1000.0
    rate = float(c.get("rate", 50.0))
    cfg = AgentConfig(
        sysid=sysid,
        fc=parse_fc_url(f"udpout://127.0.0.1:{a['port']}"),
        api=c.get("api", "pymavlink"),
        peers={},
        rate=rate,
        phase=float(a.get("phase", 0.0)),
        max_clock_offset_s=float(c.get("max_clock_offset_s", 0.05)),
        sensor=str(c.get("sensor", "none")),
        exit_when_landed=False,
        log_dir=Path(c["log_dir"]) if c.get("log_dir") else None,
    )
    wall = (lambda: time.time() + off) if off else time.time
    tlog = open_tlog(cfg)
    agent = WireAgent(cfg, link, make_autopilot(cfg, tlog=tlog, wall=wall), tlog=tlog, wall=wall)
    agent.seq_at_peer_kill = {}
    agent.loop_stats = CountingLoopStats(1.0 / rate, lambda: agent.life.flying)
    agent.loss_p = float(c.get("loss", 0.0))
    agent.loss_rng = np.random.default_rng([int(c.get("seed", 0)), sysid, 0x1055])
    return agent, link


def agent_stats(agent: WireAgent, link: TimedMqttLink, killed: bool) -> dict[str, Any]:
    ls = agent.loop_stats
    assert isinstance(ls, CountingLoopStats)
    nl = agent.nlink
    return {
        "sysid": agent.cfg.sysid,
        "autopilot_link": type(agent.fc).__name__,  # the backend that flew: --api, checked
        "phase": str(agent.life.phase),
        "killed": killed,
        "failsafes": list(agent.stats.failsafes),
        "ticks": ls.ticks,
        "missed": ls.missed,
        "skipped": ls.skipped,
        "worst_late_ms": ls.worst * 1e3,
        "miss_at": ls.miss_at,
        "miss_by_s": ls.miss_by_s,
        "loop": ls.summary(),
        "setpoints": agent.stats.setpoints,
        "track_err_rms": (
            math.sqrt(float(np.mean(np.square(agent.stats.track_err))))
            if agent.stats.track_err
            else None
        ),
        "nbr_sent": nl.sent if nl else 0,
        "nbr_accepted": nl.accepted if nl else 0,
        "nbr_sent_to_killed": agent.sent_to_killed(),
        "nbr_rejected": dict(nl.table.rejected) if nl else {},
        "nbr_stale": nl.table.stale if nl else 0,
        "loss_seen": agent.loss.seen if agent.loss else 0,
        "loss_dropped": agent.loss.dropped if agent.loss else 0,
        "commands": getattr(link, "received", []),
        "mqtt_connects": link.connects,
    }


async def main() -> None:
    gc.callbacks.append(GC)
    inbox = lines()
    c = (await anext(inbox))["config"]
    made = [build(c, a) for a in c["agents"]]
    for agent, _ in made:
        await agent.open()
    emit({"bound": {str(a.cfg.sysid): a.neighbour_port for a, _ in made}})
    msg = await anext(inbox)
    peers = {
        int(s): Peer(int(s), int(v[0]), "127.0.0.1", int(v[1])) for s, v in msg["peers"].items()
    }
    for agent, _ in made:
        agent.set_peers(peers)
    tasks = {
        a.cfg.sysid: asyncio.create_task(a.run(), name=f"agent-{a.cfg.sysid}") for a, _ in made
    }
    killed: set[int] = set()
    # Everything built so far (libraries, agents, links) lives to the end: out of the
    # collector's sight, a full collection no longer walks it (a 45 ms pause at 50 agents
    # per worker, two deadlines missed by every agent of the worker).
    gc.collect()
    gc.freeze()
    emit({"running": {"cpu_s": time.process_time()}})
    try:
        async for msg in inbox:
            if "kill" in msg:
                s = int(msg["kill"])
                t = tasks.get(s)
                if t is not None:
                    t.cancel()
                    killed.add(s)
                    emit({"killed": s, "utc": time.time()})
            elif "peer_killed" in msg:
                for a, _ in made:
                    a.peer_killed(int(msg["peer_killed"]))
            elif "stop" in msg:
                break
            elif "stats" in msg:
                emit({"progress": [agent_stats(a, ln, a.cfg.sysid in killed) for a, ln in made]})
    finally:
        for t in tasks.values():
            t.cancel()
        # Bounded: an agent stuck in its clean-up must not cost the report its stats.
        _, stuck = await asyncio.wait(list(tasks.values()), timeout=15)
        for t in stuck:
            emit({"warning": f"agent task {t.get_name()} did not stop within 15 s"})
    errors = [
        f"agent {s}: {t.exception()!r}"
        for s, t in tasks.items()
        if t.done() and not t.cancelled() and t.exception() is not None
    ]
    emit(
        {
            "stats": {
                "agents": [agent_stats(a, ln, a.cfg.sysid in killed) for a, ln in made],
                "cpu_s": time.process_time(),
                "cpu_user_s": os.times().user,  # of which in Python (user) / the kernel (sys)
                "cpu_sys_s": os.times().system,
                "errors": errors,
                "gc": GC.summary(),
            }
        }
    )


class GcPauses:
    """Garbage-collector pauses in this process: count and worst per generation [s]."""

    def __init__(self) -> None:
        self.t0 = 0.0
        self.count = [0, 0, 0]
        self.worst = [0.0, 0.0, 0.0]
        self.long = 0  # pauses of 10 ms or more

    def __call__(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self.t0 = time.perf_counter()
            return
        g = info["generation"]
        d = time.perf_counter() - self.t0
        self.count[g] += 1
        self.worst[g] = max(self.worst[g], d)
        self.long += d >= 0.01

    def summary(self) -> dict[str, Any]:
        return {
            "count": self.count,
            "worst_ms": [round(w * 1e3, 2) for w in self.worst],
            "pauses_10ms": self.long,
        }


GC = GcPauses()


def _run() -> None:
    prof_dir = os.environ.get("SKYFORM_WIRE_PROFILE")  # a folder: one cProfile dump per worker
    if not prof_dir:
        asyncio.run(main())
        return
    import cProfile

    prof = cProfile.Profile()
    try:
        prof.runcall(asyncio.run, main())
    finally:
        prof.dump_stats(str(Path(prof_dir) / f"agents-{os.getpid()}.prof"))


if __name__ == "__main__":
    try:
        _run()
    except StopAsyncIteration:
        pass
    except Exception as exc:
        emit({"error": f"agent worker: {exc!r}"})
        raise
