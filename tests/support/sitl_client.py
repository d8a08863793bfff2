"""A GCS for the SITL tests: pymavlink on a non-blocking UDP socket to one vehicle port."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable
from typing import Any

from shared.mavlink_dialect import mav
from sim.sitl import Flavour
from tests.support.timing import slow

__all__ = ["FAST_PARAMS", "Client"]

FAST_PARAMS = {
    Flavour.PX4: {"MPC_TKO_SPEED": 3.0, "MPC_LAND_SPEED": 2.0, "COM_DISARM_LAND": 0.3},
    Flavour.ARDUPILOT: {"WPNAV_SPEED_UP": 600.0, "LAND_SPEED": 200.0},
}
"""SITL parameters for a faster take-off, landing and disarm than the autopilots'
defaults (m/s, cm/s, s): shorter tests."""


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
        """The next message of type ``mtype`` (matching ``where``); AssertionError after
        ``within`` s (scaled by SKYFORM_TEST_SLOWDOWN)."""
        for _ in range(max(1, int(slow(within) / 0.01))):
            self.pump()
            for k, m in enumerate(self.inbox):
                if m.get_type() == mtype and (where is None or where(m)):
                    del self.inbox[: k + 1]
                    return m
            await asyncio.sleep(0.01)
        raise AssertionError(f"no {mtype} within {slow(within):g} s")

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
