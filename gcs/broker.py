"""The embedded MQTT broker (amqtt) that ``--mqtt embedded`` runs in-process."""

from __future__ import annotations

import asyncio
import logging
import socket
from collections.abc import Iterator, Mapping
from types import TracebackType
from typing import Any

from amqtt.broker import Broker

from shared.errors import Refusal

__all__ = ["EmbeddedBroker", "free_port", "port_taken"]

log = logging.getLogger("skyform.gcs.broker")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port the OS says is free right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def bind_error(host: str, port: int) -> OSError | None:
    """Why a TCP listener cannot bind ``host:port`` (name unresolved, port taken,
    address not ours), or None when it can: checked before a server starts."""
    try:
        family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(addr)
    except OSError as exc:
        return exc
    return None


def port_taken(host: str, port: int) -> bool:
    return bind_error(host, port) is not None


class _Subscriptions(dict[str, list[tuple[Any, int]]]):
    """amqtt's topic filter → subscribers table, walked over a snapshot: amqtt awaits
    inside its loops over it (a reconnecting client's retained messages, each broadcast's
    topic filtering), and another client subscribing meanwhile raised "dictionary changed
    size during iteration", which dropped the connecting client (agents reconnecting
    together after a GCS restart)."""

    def __iter__(self) -> Iterator[str]:
        return iter(list(super().keys()))

    def items(self) -> Any:
        return list(super().items())


class _Broker(Broker):  # type: ignore[misc]  # amqtt ships no type information
    """amqtt 0.12.1's Broker with its reconnect path mended (constraints.txt pins it)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._subscriptions = _Subscriptions()

    async def _publish_retained_messages_for_subscription(
        self, subscription: tuple[str, int], session: Any
    ) -> None:
        # On a session's reconnect amqtt offers it the retained messages of every filter
        # any client subscribed to (an agent got every vehicle's assignment and every
        # show): only the session's own filters, at the QoS it asked for.
        topic_filter = subscription[0]
        subs = self._subscriptions.get(topic_filter, ())
        mine = [q for s, q in subs if s.client_id == session.client_id]
        if mine:
            await super()._publish_retained_messages_for_subscription(
                (topic_filter, max(mine)), session
            )


class EmbeddedBroker:
    """``async with EmbeddedBroker(port=0) as b: ... b.port`` (0 picks a free port).

    With ``users`` (username → ``$7$`` password hash, from a provisioned fleet) it takes
    only those logins and holds each to the fleet's topic rules (``gcs.broker_auth``);
    without, any client may connect and do anything (a bench or a test, no fleet)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 1884,
        users: Mapping[str, str] | None = None,
        listen: tuple[str, int, str | None, str | None] | None = None,
    ) -> None:
        self.host = host
        self.port = port or free_port(host)
        self.users = dict(users) if users is not None else None
        # a second listener for the field network, (host, port, certfile, keyfile): TLS
        # where the files are given; the first stays on ``host`` for the GCS's own client
        self.listen = listen
        self._broker: Broker | None = None

    async def start(self) -> None:
        if self.listen is not None and port_taken(self.listen[0], self.listen[1]):
            raise Refusal(
                f"port {self.listen[1]} is taken",
                where="--mqtt-port",
                why="another broker or program uses it on that interface; pick another",
            )
        if port_taken(self.host, self.port):
            raise Refusal(
                f"port {self.port} is taken",
                where="--mqtt-port",
                why="another broker (a system Mosquitto holds 1883) or program uses it; "
                "pick another with --mqtt-port",
            )
        plugins: dict[str, Any] = {
            "amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}
        }
        if self.users is not None:
            plugins = {
                "gcs.broker_auth.FleetLoginPlugin": {"users": self.users},
                "gcs.broker_auth.FleetTopicPlugin": {"enabled": True},
            }
        listeners: dict[str, Any] = {"default": {"type": "tcp", "bind": f"{self.host}:{self.port}"}}
        if self.listen is not None:
            lhost, lport, cert, key = self.listen
            field: dict[str, Any] = {"type": "tcp", "bind": f"{lhost}:{lport}"}
            if cert is not None and key is not None:
                field |= {"ssl": True, "certfile": cert, "keyfile": key}
            listeners["field"] = field
        self._broker = _Broker({"listeners": listeners, "plugins": plugins})
        await asyncio.wait_for(self._broker.start(), 10)

    async def stop(self, timeout_s: float = 5.0) -> None:
        """Shut the broker down; returns within about ``2 * timeout_s`` whatever amqtt does.

        amqtt 0.12 can hang in shutdown while a client is still connected (a session's
        reader never signals that it stopped), and it swallows a cancellation that lands
        in a writer's close, so ``asyncio.wait_for`` (which waits for the cancelled
        coroutine to finish) could wait for ever there: the GCS's lifespan never ended
        and a test stuck in it until pytest's timeout. Here the shutdown is waited for
        ``timeout_s``, then cancelled again and again until it stops."""
        if self._broker is None:
            return
        broker, self._broker = self._broker, None
        # Stop listening first: amqtt closes its listeners only after every session has
        # been cleaned up, so a shutdown that hangs there held the port, and a GCS started
        # again at once (a restart at the field) found its broker port taken.
        for server in getattr(broker, "_servers", {}).values():
            instance = getattr(server, "instance", None)
            if isinstance(instance, asyncio.Server):
                instance.close()
        task = asyncio.ensure_future(broker.shutdown())
        done, _ = await asyncio.wait({task}, timeout=timeout_s)
        if done:
            task.result()
            return
        log.warning("embedded broker on port %d did not stop in %.0f s", self.port, timeout_s)
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while not task.done() and loop.time() < end:
            task.cancel()  # again: an earlier cancellation may have been swallowed
            await asyncio.wait({task}, timeout=0.05)
        if not task.done():
            log.warning("embedded broker on port %d ignores cancellation", self.port)
        elif not task.cancelled() and task.exception() is not None:
            log.warning("embedded broker shutdown failed: %r", task.exception())

    async def __aenter__(self) -> EmbeddedBroker:
        await self.start()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.stop()
