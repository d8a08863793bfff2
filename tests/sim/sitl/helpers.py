"""Small helpers for the SITL tests: polling with a deadline, one-vehicle fleets, a client."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Awaitable, Callable
from typing import Any

from hypothesis import HealthCheck, settings

from shared.mavlink_dialect import mav
from sim.sitl import Flavour, FleetConfig

Connect = Callable[..., Awaitable["Client"]]
"""The ``connect`` fixture: ``await connect(fleet, link=0)``, a client that heard a HEARTBEAT."""


UNDER_LOAD = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
"""Hypothesis settings for a busy machine: no per-example deadline, no "generation too slow"
check (both measure wall time, which a loaded CPU stretches; neither is what is tested)."""


async def eventually(pred: Callable[[], bool], within: float, what: str = "condition") -> None:
    """Poll ``pred`` every 20 ms until it holds; AssertionError after ``within`` seconds."""
    for _ in range(max(1, int(within / 0.02))):
        if pred():
            return
        await asyncio.sleep(0.02)
    raise AssertionError(f"{what} did not happen within {within} s")


def one_vehicle(flavour: Flavour = Flavour.PX4, **fields: Any) -> FleetConfig:
    """One ideal vehicle of ``flavour`` on free ports at 4x real time, the SITL tests' usual
    fleet; ``fields`` are other :class:`FleetConfig` fields (or override these)."""
    usual: dict[str, Any] = {"ideal": True, "n": 1, "base_port": 0, "gcs_base_port": 0}
    return FleetConfig(**(usual | {"flavour": flavour, "speedup": 4.0} | fields))


class Client:
    """A GCS on a non-blocking UDP socket that sends to one vehicle port (udpout)."""

    def __init__(self, port: int, sysid: int = 255, signing_key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.connect(("127.0.0.1", port))
        self.mav: Any = mav.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.inbox: list[Any] = []

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.send(buf)

    def pump(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, ConnectionRefusedError):
                return
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.inbox.append(m)

    async def recv(
        self, mtype: str, within: float = 3.0, where: Callable[[Any], bool] | None = None
    ) -> Any:
        """The next message of type ``mtype`` (matching ``where``); AssertionError on timeout."""
        for _ in range(max(1, int(within / 0.01))):
            self.pump()
            for k, m in enumerate(self.inbox):
                if m.get_type() == mtype and (where is None or where(m)):
                    del self.inbox[: k + 1]
                    return m
            await asyncio.sleep(0.01)
        raise AssertionError(f"no {mtype} within {within} s")

    async def none(
        self, mtype: str, within: float, where: Callable[[Any], bool] | None = None
    ) -> None:
        """Assert that no ``mtype`` (matching ``where``) arrives for ``within`` seconds."""
        try:
            m = await self.recv(mtype, within, where)
        except AssertionError:
            return
        raise AssertionError(f"unexpected {m}")

    def hello(self) -> None:
        self.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))

    async def command(self, cmd: int, *params: float, target: int = 1, within: float = 3.0) -> int:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.inbox.clear()
        self.send(mav.MAVLink_command_long_message(target, 1, cmd, 0, *p))
        ack = await self.recv("COMMAND_ACK", within, lambda m: m.command == cmd)
        return int(ack.result)
