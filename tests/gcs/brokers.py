"""Brokers for the GCS tests: a private Mosquitto on an OS-chosen port, or embedded amqtt."""

from __future__ import annotations

import asyncio
import shutil
import socket
import time
from pathlib import Path
from subprocess import DEVNULL

from gcs.broker import EmbeddedBroker, free_port

MOSQUITTO = shutil.which("mosquitto") or (
    "/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None
)


def _wait_port(port: int, up: bool, timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as s:
            s.settimeout(0.2)
            ok = s.connect_ex(("127.0.0.1", port)) == 0
        if ok == up:
            return
        time.sleep(0.02)
    raise TimeoutError(f"port {port} not {'up' if up else 'down'}")


class Mosquitto:
    """A private Mosquitto (no persistence): start(), stop(), restart() on the same port."""

    def __init__(self, workdir: Path) -> None:
        assert MOSQUITTO is not None
        self.port = free_port()
        self.conf = workdir / "mosquitto.conf"
        self.conf.write_text(
            f"listener {self.port} 127.0.0.1\nallow_anonymous true\nmax_queued_messages 100000\n"
        )
        self.proc: asyncio.subprocess.Process | None = None

    async def start(self) -> None:
        assert MOSQUITTO is not None
        self.proc = await asyncio.create_subprocess_exec(
            MOSQUITTO, "-c", str(self.conf), stdout=DEVNULL, stderr=DEVNULL
        )
        await asyncio.to_thread(_wait_port, self.port, True)

    async def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            await asyncio.wait_for(self.proc.wait(), 5)
            self.proc = None
            await asyncio.to_thread(_wait_port, self.port, False)

    async def restart(self) -> None:
        await self.stop()
        await self.start()


class Embedded:
    def __init__(self) -> None:
        self.broker = EmbeddedBroker(port=0)
        self.port = self.broker.port

    async def start(self) -> None:
        await self.broker.start()

    async def stop(self) -> None:
        await self.broker.stop()

    async def restart(self) -> None:
        await self.stop()
        self.broker = EmbeddedBroker(port=self.port)
        await self.start()
