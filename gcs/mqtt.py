"""The GCS side of the fleet protocol over aiomqtt 2.x: reconnecting client, ack'd delivery.

``FleetLink.run()`` owns the connection for the life of the app: it connects,
subscribes, re-publishes every retained message the GCS holds (a broker that
restarted without persistence gets the show back), then folds incoming
telemetry, presence and acks into the registry and the ack tracker. When the
connection drops it waits with exponential backoff (0.2 s → 5 s) and tries again.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import time
from collections.abc import Callable, Container, Mapping

import aiomqtt
from pydantic import ValidationError

from gcs.acks import AckTracker, Delivery
from gcs.fleet import FleetRegistry
from gcs.settings import BrokerUrl
from gcs.telemetry_in import TelemetryIn
from shared.command_auth import Sealer
from shared.fleet_protocol import QOS, Ack, Presence, Topics, parse_vehicle_topic

__all__ = ["FleetLink", "Outgoing"]

log = logging.getLogger("skyform.gcs.mqtt")

Outgoing = tuple[str, bytes, str, bool]
"""(topic, payload, ack id, retain) for one vehicle"""


def _not_in(sysid: int, cancelled: Container[int]) -> bool:
    return sysid not in cancelled


class FleetLink:
    def __init__(
        self,
        url: BrokerUrl,
        registry: FleetRegistry,
        tracker: AckTracker,
        client_id: str = "skyform-gcs",
        connect_timeout_s: float = 5.0,
        sealer: Sealer | None = None,
        now: Callable[[], float] = time.time,
        valid_s: Mapping[str, float] | None = None,
    ) -> None:
        self.url = url
        self.sealer = sealer
        """seals each vehicle's commands and assignments (shared.command_auth); None: sent
        as they are"""
        self._now = now
        self._valid_s = dict(valid_s or {"cmd": 30.0, "assign": 86400.0})
        self.registry = registry
        self.tracker = tracker
        self.client_id = client_id
        self.connect_timeout_s = connect_timeout_s
        self.connected = asyncio.Event()
        self.connects = 0
        self.bad_messages = 0
        self._client: aiomqtt.Client | None = None
        self._retained: dict[str, bytes] = {}
        self.telemetry_in = TelemetryIn(
            url, registry, f"{client_id}-tel", connect_timeout_s=connect_timeout_s
        )

    # -- connection loop ------------------------------------------------------
    def _make_client(self) -> aiomqtt.Client:
        u = self.url
        return aiomqtt.Client(
            u.host,
            u.port,
            username=u.username,
            password=u.password,
            identifier=self.client_id,
            clean_session=False,
            keepalive=10,
            timeout=self.connect_timeout_s,
            will=aiomqtt.Will(Topics.gcs_presence, Presence(online=False).encode(), 1, True),
            tls_params=aiomqtt.TLSParameters(ca_certs=u.ca_file) if u.tls else None,
            max_queued_incoming_messages=200_000,
        )

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self.telemetry_in.run(), name="gcs-telemetry-in")
            await self._run_main()

    async def _run_main(self) -> None:
        backoff = 0.2
        while True:
            try:
                async with self._make_client() as client:
                    try:
                        await self._on_connect(client)
                        backoff = 0.2
                        async for msg in client.messages:
                            self._dispatch(str(msg.topic), msg.payload)
                    except asyncio.CancelledError:
                        # An embedded broker stops with this GCS and every agent loses
                        # its connection, which is what they watch; a message broadcast
                        # into that shutdown is what hangs amqtt's (its port then stays
                        # bound and a restarted GCS cannot listen).
                        if not self.url.embedded:
                            await self._say_offline(client)
                        raise
            except aiomqtt.MqttError as exc:
                log.warning("broker %s:%s: %s", self.url.host, self.url.port, exc)
            finally:
                self._client = None
                self.connected.clear()
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, 5.0)

    async def _on_connect(self, client: aiomqtt.Client) -> None:
        # telemetry comes in on its own connection (gcs.telemetry_in), parsed in batches
        await client.subscribe(
            [
                (Topics.all_vehicles("ack"), QOS["ack"]),
                (Topics.all_vehicles("presence"), QOS["presence"]),
                (Topics.all_vehicles("event"), QOS["event"]),
            ]
        )
        await client.publish(Topics.gcs_presence, Presence(online=True).encode(), 1, retain=True)
        for topic, payload in list(self._retained.items()):
            await client.publish(topic, self._sealed(topic, payload), 1, retain=True)
        try:  # "connected" means telemetry flows too (best effort: commands need not wait)
            await asyncio.wait_for(self.telemetry_in.subscribed.wait(), self.connect_timeout_s)
        except TimeoutError:
            log.warning("telemetry subscription not up yet; continuing without it")
        self._client = client
        self.connects += 1
        self.connected.set()

    def _sealed(self, topic: str, payload: bytes) -> bytes:
        """``payload`` sealed for its vehicle when it is one's command or assignment (an
        empty one clears a retained message: nothing to seal)."""
        parsed = parse_vehicle_topic(topic)
        if self.sealer is None or parsed is None or not payload or parsed[1] not in self._valid_s:
            return payload
        sysid, kind = parsed
        if sysid not in self.sealer.keys:
            log.warning("vehicle %d is not provisioned: its %s goes out unsealed", sysid, kind)
            return payload
        return self.sealer.seal(sysid, topic, payload, self._now(), self._valid_s[kind])

    @staticmethod
    async def _say_offline(client: aiomqtt.Client) -> None:
        """On a clean stop: the broker sends the last will only for a lost connection, and
        an agent must not take a GCS that was shut down for one that is still there."""
        offline = Presence(online=False).encode()
        with contextlib.suppress(aiomqtt.MqttError, TimeoutError):
            await client.publish(Topics.gcs_presence, offline, 1, retain=True, timeout=1.0)

    def _dispatch(self, topic: str, payload: object) -> None:
        parsed = parse_vehicle_topic(topic)
        if parsed is None or not isinstance(payload, bytes | bytearray):
            return
        sysid, kind = parsed
        try:
            # telemetry is not subscribed here: gcs.telemetry_in takes it, range-checked
            if kind == "ack":
                self.tracker.resolve(Ack.model_validate_json(payload))
            elif kind == "presence" and payload:
                self.registry.presence(sysid, Presence.model_validate_json(payload).online)
        except ValidationError:
            self.bad_messages += 1

    # -- publishing -----------------------------------------------------------
    async def publish(
        self,
        topic: str,
        payload: bytes,
        qos: int,
        retain: bool = False,
        timeout_s: float = 5.0,
        still_wanted: Callable[[], bool] | None = None,
    ) -> None:
        """Publish once the link is up; raises TimeoutError past the deadline.

        ``still_wanted`` is asked right before the message is handed to the client (after
        any wait for the link): False drops it. aiomqtt queues the message in paho before
        its first suspension, so nothing published after that answer can overtake it."""
        async with asyncio.timeout(timeout_s):
            while True:
                await self.connected.wait()
                client = self._client
                if client is None:
                    await asyncio.sleep(0.05)
                    continue
                if still_wanted is not None and not still_wanted():
                    return
                try:
                    await client.publish(topic, self._sealed(topic, payload), qos, retain=retain)
                    return
                except aiomqtt.MqttError:
                    await asyncio.sleep(0.1)

    async def retain(self, topic: str, payload: bytes, timeout_s: float = 5.0) -> None:
        """Hold a retained message: published now and after every reconnect."""
        self._retained[topic] = payload
        with contextlib.suppress(TimeoutError):
            await self.publish(topic, payload, 1, retain=True, timeout_s=timeout_s)

    async def unretain(self, topic: str, timeout_s: float = 5.0) -> None:
        self._retained.pop(topic, None)
        with contextlib.suppress(TimeoutError):
            await self.publish(topic, b"", 1, retain=True, timeout_s=timeout_s)

    async def deliver(
        self,
        out: Mapping[int, Outgoing],
        deadline_s: float,
        retry_s: float,
        cancelled: Container[int] = (),
    ) -> Delivery:
        """Send one message per vehicle, re-send the unanswered every ``retry_s``, until all
        have answered or ``deadline_s`` passes.

        A vehicle that turns up in ``cancelled`` (a live set another task adds to) is not
        sent to again from then on, not even a copy waiting for the link, and is no longer
        waited for (from the next re-send round on); it is reported in ``cancelled``
        unless it answered first."""
        result = Delivery()
        futs = {sysid: self.tracker.expect(o[2]) for sysid, o in out.items()}
        pending = set(out)
        loop = asyncio.get_running_loop()
        end = loop.time() + deadline_s
        try:
            while pending and loop.time() < end:
                pending -= {s for s in pending if s in cancelled}
                if not pending:
                    break
                result.attempts += 1
                for sysid in sorted(pending):
                    topic, payload, _, retain = out[sysid]
                    left = end - loop.time()
                    if left <= 0:
                        break
                    if sysid in cancelled:
                        continue
                    with contextlib.suppress(TimeoutError):
                        qos = 1
                        if retain:
                            self._retained[topic] = payload
                        await self.publish(
                            topic,
                            payload,
                            qos,
                            retain,
                            timeout_s=left,
                            still_wanted=functools.partial(_not_in, sysid, cancelled),
                        )
                wait = [futs[s] for s in pending]
                left = min(retry_s, end - loop.time())
                if left > 0:
                    await asyncio.wait(wait, timeout=left)
                for s in list(pending):
                    if futs[s].done():
                        pending.discard(s)
        finally:
            for sysid, o in out.items():
                f = futs[sysid]
                if f.done() and not f.cancelled():
                    ack = f.result()
                    if ack.ok:
                        result.acked.append(sysid)
                        result.notes[sysid] = ack.detail
                    else:
                        result.refused[sysid] = ack.detail or "refused"
                elif sysid in cancelled:
                    result.cancelled.append(sysid)
                else:
                    result.missing.append(sysid)
                self.tracker.forget(o[2])
        result.acked.sort()
        result.missing.sort()
        result.cancelled.sort()
        return result
