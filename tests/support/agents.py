"""Simulated agents for the GCS tests: the real MqttLink, a tiny fake lifecycle behind it."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

from companion.ground_link import AgentStatus, GroundCommand, Hold, Land, LoadShow, Rtl, StartAt
from companion.mqtt_link import MqttLink
from shared.credentials import VehicleCredentials
from shared.fleet_protocol import START_CANCELLED
from shared.show import compile_show, parse_show

__all__ = ["SimAgent", "agents_at_homes", "running_agents"]


@dataclass
class SimAgent:
    sysid: int
    pos: tuple[float, float, float] | None
    phase: str = "idle"
    slot: int | None = None
    received: list[GroundCommand] = field(default_factory=list)
    clock_offset_ms: float = 2.0
    led: tuple[int, int, int] | None = None  # live LED colour reported (None: not reported)
    geo: tuple[float, float, float] | None = None  # the autopilot's lat, lon, alt AMSL
    clock_bound_s: float = 2.0  # the link's allowance for a command past its expiry
    link: MqttLink | None = None
    stopping: bool = False
    """set by :func:`running_agents` before it cancels the agent"""
    start_phase: str = "armed"
    """the phase a start puts it in ("preflight": waiting on the ground to arm, where a
    hold, land, rtl or abort calls the start off, as the real agent's does)"""
    creds: VehicleCredentials | None = None
    """provisioned credentials: the broker login, and the key commands are sealed with"""
    refuse_loads: str | None = None
    """when set, every load is refused with this detail and changes nothing (as a real
    agent in the air refuses one)"""

    async def run(self, port: int, hz: float = 20.0) -> None:
        c = self.creds
        async with MqttLink(
            self.sysid, "127.0.0.1", port, clock_bound_s=self.clock_bound_s,
            username=c.username if c else None, password=c.password if c else None,
            key=c.key_bytes if c else None,
        ) as link:  # fmt: skip
            self.link = link
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._publish(link, hz))
                async for cmd in link.commands():
                    self.received.append(cmd)
                    if self.phase == "preflight" and not isinstance(cmd, LoadShow | StartAt):
                        self.phase = "loaded"
                        await link.ack(cmd.command_id, True, START_CANCELLED)
                        continue
                    if isinstance(cmd, LoadShow) and self.refuse_loads is not None:
                        await link.ack(cmd.command_id, False, self.refuse_loads)
                        continue
                    if isinstance(cmd, LoadShow):
                        self.phase, self.slot = "loaded", cmd.slot
                    elif isinstance(cmd, StartAt):
                        self.phase = self.start_phase
                    elif isinstance(cmd, Land):
                        self.phase = "landing"
                    elif isinstance(cmd, Hold):
                        self.phase = "hold"
                    elif isinstance(cmd, Rtl):
                        self.phase = "rtl"
                    else:
                        self.phase = "landing"
                    await link.ack(cmd.command_id, True)

    async def _publish(self, link: MqttLink, hz: float) -> None:
        # ``while not stopping``, not ``while True``: on a busy machine aiomqtt's publish
        # waits for paho's send confirmation in ``asyncio.wait_for``, which on Python
        # 3.11 drops a cancellation that arrives as the confirmation does; this loop then
        # published on for ever while the TaskGroup around it waited (the GCS tests'
        # 60 s pytest timeouts: test_flow and test_live_server hung in running_agents)
        while not self.stopping:
            await link.publish_state(
                AgentStatus(
                    sysid=self.sysid,
                    slot=self.slot,
                    phase=self.phase,
                    show_time=None,
                    pos=self.pos,
                    vel=(0.0, 0.0, 0.0),
                    battery=0.95,
                    armed=self.phase == "armed",
                    fc_link=True,
                    clock_offset_s=None,
                    neighbours_alive=0,
                    failsafe="",
                    led=self.led,
                    geo=self.geo,
                    extra={"clock_offset_ms": self.clock_offset_ms, "preflight_ok": True},
                )
            )
            await asyncio.sleep(1.0 / hz)

    def kinds(self) -> list[str]:
        return [type(c).__name__ for c in self.received]


@contextlib.asynccontextmanager
async def running_agents(agents: list[SimAgent], port: int) -> AsyncIterator[list[SimAgent]]:
    tasks = [asyncio.create_task(a.run(port)) for a in agents]
    try:
        yield agents
    finally:
        for a in agents:
            a.stopping = True
        for t in tasks:
            t.cancel()
        for t in tasks:
            # cancel again until it ends: one cancellation may be lost (see _publish)
            while not t.done():
                await asyncio.wait({t}, timeout=1.0)
                t.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await t


def agents_at_homes(data: bytes, first_sysid: int = 11) -> list[SimAgent]:
    """One agent per slot of the show ``data``, each standing on a home (m, show frame) in
    reverse order: slot i is flown by sysid ``first_sysid + n - i``."""
    homes = compile_show(parse_show(data)).homes
    n = len(homes)
    return [
        SimAgent(first_sysid + k, tuple(float(c) for c in homes[n - 1 - k]))  # type: ignore[arg-type]
        for k in range(n)
    ]
