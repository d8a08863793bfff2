"""The embedded MQTT broker (amqtt) that ``--mqtt embedded`` runs in-process."""

from __future__ import annotations

import asyncio
import logging
import socket
from types import TracebackType

from amqtt.broker import Broker

from shared.errors import ConfigError

__all__ = ["EmbeddedBroker", "free_port"]

log = logging.getLogger("skyform.gcs.broker")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port the OS says is free right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _port_taken(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


class EmbeddedBroker:
    """``async with EmbeddedBroker(port=0) as b: ... b.port`` (0 picks a free port)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 1884) -> None:
        self.host = host
        self.port = port or free_port(host)
        self._broker: Broker | None = None

    async def start(self) -> None:
        if _port_taken(self.host, self.port):
            raise ConfigError(
                f"port {self.port} is taken",
                where="--mqtt-port",
                why="another broker (a system Mosquitto holds 1883) or program uses it; "
                "pick another with --mqtt-port",
            )
        self._broker = Broker(
            {
                "listeners": {"default": {"type": "tcp", "bind": f"{self.host}:{self.port}"}},
                "plugins": {
                    "amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}
                },
            }
        )
        await asyncio.wait_for(self._broker.start(), 10)

    async def stop(self) -> None:
        if self._broker is not None:
            broker, self._broker = self._broker, None
            try:
                await asyncio.wait_for(broker.shutdown(), 5)
            except TimeoutError:  # amqtt 0.12 can hang while clients are still connected
                log.warning("embedded broker on port %d did not stop in 5 s", self.port)

    async def __aenter__(self) -> EmbeddedBroker:
        await self.start()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.stop()
