"""Brokers for the GCS tests: a private Mosquitto on an OS-chosen port, or embedded amqtt."""

from __future__ import annotations

import asyncio
import contextlib
import getpass
import shutil
import socket
import time
from collections.abc import AsyncIterator
from pathlib import Path
from subprocess import DEVNULL

import pytest

from gcs.broker import EmbeddedBroker, free_port
from tests.support.timing import slow

__all__ = ["KINDS", "MOSQUITTO", "Embedded", "Mosquitto", "any_broker_for", "running"]

MOSQUITTO = shutil.which("mosquitto") or (
    "/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None
)

KINDS = [
    pytest.param(
        "mosquitto", marks=pytest.mark.skipif(MOSQUITTO is None, reason="no mosquitto binary")
    ),
    "amqtt",
]
"""the brokers a test runs against once each (``pytest.mark.parametrize`` or fixture params)"""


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
    """A private Mosquitto (no persistence): start(), stop(), restart() on the same port.

    With ``fleet_dir`` (what ``skyform gcs provision`` wrote) it runs the provisioned
    ``mosquitto/mosquitto.conf`` as written, in that folder, on a port of its own."""

    def __init__(
        self, workdir: Path, fleet_dir: Path | None = None, tls: tuple[Path, Path] | None = None
    ) -> None:
        assert MOSQUITTO is not None
        self.port = free_port()
        self.cwd: Path | None = None
        if fleet_dir is None:
            self.conf = workdir / "mosquitto.conf"
            self.conf.write_text(
                f"listener {self.port} 127.0.0.1\nallow_anonymous true\n"
                "max_queued_messages 100000\n"
            )
        else:
            self.cwd = fleet_dir / "mosquitto"
            text = (self.cwd / "mosquitto.conf").read_text()
            assert "\nlistener 1883\n" in text
            self.conf = workdir / "mosquitto-fleet.conf"
            # its port, and run as the user who owns the files (0600), as the comment says
            listener = f"\nlistener {self.port} 127.0.0.1\n"
            if tls is not None:  # the configuration's TLS lines, with these files
                listener += f"certfile {tls[0]}\nkeyfile {tls[1]}\n"
            text = text.replace("\nlistener 1883\n", listener)
            text = text.replace("\nuser mosquitto\n", f"\nuser {getpass.getuser()}\n")
            self.conf.write_text(text)
        self.proc: asyncio.subprocess.Process | None = None

    async def start(self) -> None:
        assert MOSQUITTO is not None
        self.proc = await asyncio.create_subprocess_exec(
            MOSQUITTO, "-c", str(self.conf), stdout=DEVNULL, stderr=DEVNULL, cwd=self.cwd
        )
        await asyncio.to_thread(_wait_port, self.port, True, slow(5))

    async def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            await asyncio.wait_for(self.proc.wait(), slow(5))
            self.proc = None
            await asyncio.to_thread(_wait_port, self.port, False, slow(5))

    async def restart(self) -> None:
        await self.stop()
        await self.start()


class Embedded:
    def __init__(self, users: dict[str, str] | None = None) -> None:
        self.users = users
        self.broker = EmbeddedBroker(port=0, users=users)
        self.port = self.broker.port

    async def start(self) -> None:
        await self.broker.start()

    async def stop(self) -> None:
        await self.broker.stop()

    async def restart(self) -> None:
        await self.stop()
        self.broker = EmbeddedBroker(port=self.port, users=self.users)
        await self.start()


def any_broker_for(workdir: Path) -> Mosquitto | Embedded:
    """Mosquitto when installed, else the embedded broker (not started)."""
    return Mosquitto(workdir) if MOSQUITTO else Embedded()


@contextlib.asynccontextmanager
async def running(broker: Mosquitto | Embedded) -> AsyncIterator[Mosquitto | Embedded]:
    """``broker`` started, and stopped at the end, pass or fail."""
    await broker.start()
    try:
        yield broker
    finally:
        await broker.stop()
