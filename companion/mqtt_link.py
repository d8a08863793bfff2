"""The agent side of the fleet protocol: a :class:`~companion.ground_link.GroundLink` over MQTT.

Topic layout and payloads are in :mod:`shared.fleet_protocol`. The link keeps one
aiomqtt 2.x connection (persistent session, last will = offline) and reconnects
with backoff 0.2 s → 5 s. Retained assignment and show messages are merged into one
``LoadShow``; a repeated id (a retained message after a reconnect, or a re-send the
GCS made because our ack was lost) is answered with the earlier result again and is
not handed to the agent twice.

A command that arrives past its ``expires_utc`` plus ``clock_bound_s`` (the broker
queued it in our persistent session while we were offline) is answered ``ok=False,
"expired"`` and never handed to the agent. ``connected`` is True only while the broker
link is up *and* the GCS's retained presence says it is online: an external broker
outlives a crashed GCS (whose last will marks it offline), and the agent's lost-GCS
policy must see that. Before any GCS presence has been seen on a connection the link
counts as not connected (no GCS has been heard from); the GCS publishes its presence on
every connect, so with a GCS up that lasts one round trip after subscribing.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import OrderedDict
from collections.abc import Callable

import aiomqtt

from companion.ground_link import (
    Abort,
    AgentStatus,
    CommandQueue,
    GroundCommand,
    Hold,
    Land,
    LoadShow,
    Rtl,
    StartAt,
)
from shared.command_auth import Opener, SealError, unwrap_key
from shared.fleet_protocol import (
    QOS,
    Ack,
    Assignment,
    Command,
    Presence,
    ShowBlob,
    Telemetry,
    Topics,
    show_blob_parts,
    show_digest,
)

__all__ = ["MqttLink", "show_number"]

log = logging.getLogger("skyform.agent.mqtt")


def show_number(show_id: str) -> int:
    """The 32-bit show id neighbour packets carry, from the GCS's hex show id."""
    try:
        return int(show_id[:8], 16)
    except ValueError:
        return abs(hash(show_id)) & 0xFFFFFFFF


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def _text(x: object, most: int) -> str | None:
    """A non-empty string cut to ``most`` characters (what the protocol takes), else None."""
    return x[:most] if isinstance(x, str) and x else None


class MqttLink(CommandQueue):
    """``async with MqttLink(sysid, host, port) as link: async for cmd in link.commands(): …``"""

    def __init__(
        self,
        sysid: int,
        host: str = "127.0.0.1",
        port: int = 1883,
        *,
        username: str | None = None,
        password: str | None = None,
        tls: bool = False,
        ca_file: str | None = None,
        now: Callable[[], float] = time.time,
        send_timeout_s: float = 2.0,
        clock_bound_s: float = 2.0,
        key: bytes | None = None,
    ) -> None:
        self.sysid = sysid
        self._opener = Opener(key, clock_bound_s) if key is not None else None
        """with a provisioned key: every command and assignment must carry the GCS's
        seal for this vehicle (shared.command_auth), and a show must match the digest
        its sealed assignment names"""
        self.refused: dict[str, int] = {}
        """sealed messages refused, by reason"""
        self.host, self.port = host, port
        self._auth = (username, password)
        self._tls = tls
        self._ca_file = ca_file
        self._now = now
        self._send_timeout = send_timeout_s
        self.clock_bound_s = clock_bound_s
        """how far our clock may be from the GCS's: added to a command's expiry"""
        self.gcs_online: bool | None = None
        """the GCS's retained presence on this connection (None: none seen yet)"""
        self._assign_id: str | None = None
        self._client: aiomqtt.Client | None = None
        super().__init__()
        self._done: OrderedDict[str, tuple[bool, str]] = OrderedDict()
        self._seen: set[str] = set()
        self._assignment: Assignment | None = None
        self._loaded: tuple[str, str, int, str] | None = None  # show_id, sha, slot, key
        self._show_topic: str | None = None
        self._task: asyncio.Task[None] | None = None
        self.connects = 0

    # -- GroundLink -----------------------------------------------------------
    @property
    def connected(self) -> bool:
        """The broker link is up and the GCS says it is online (see the module docstring)."""
        return self._client is not None and self.gcs_online is True

    async def publish_state(self, status: AgentStatus) -> None:
        extra = status.extra
        offset = extra.get("clock_offset_ms")
        if offset is None and status.clock_offset_s is not None:
            offset = status.clock_offset_s * 1000.0
        preflight = extra.get("preflight_ok", status.fc_link and not status.failsafe)
        tel = Telemetry(
            sysid=self.sysid,
            t=self._now(),
            state=status.phase,
            show_id=self._loaded[0] if self._loaded else None,
            slot=status.slot,
            # An autopilot can report NaN (no estimate yet): sent as "unknown", since the
            # protocol refuses non-finite numbers.
            pos=status.pos if status.pos and all(map(math.isfinite, status.pos)) else None,
            battery=_finite(status.battery),
            clock_offset_ms=_finite(offset),
            clock_lag_allowed_ms=_finite(extra.get("clock_lag_allowed_ms")),
            link_quality=_finite(extra.get("link_quality")),
            preflight_ok=bool(preflight),
            preflight=_text(extra.get("preflight"), 300),
            led=status.led,
            geo=status.geo,
            assign_id=self._assign_id,
        )
        await self._send(Topics.vehicle(self.sysid, "telemetry"), tel.encode(), QOS["telemetry"])

    async def ack(self, command_id: str, ok: bool, detail: str = "") -> None:
        self._done[command_id] = (ok, detail)
        while len(self._done) > 1000:
            self._done.popitem(last=False)
        a = self._assignment
        if ok and a is not None and a.id == command_id:
            self._loaded = (a.show_id, a.sha256, a.slot, a.neighbour_key)
            self._assign_id = a.id
        msg = Ack(id=command_id, sysid=self.sysid, ok=ok, detail=detail)
        await self._send(Topics.vehicle(self.sysid, "ack"), msg.encode(), QOS["ack"])

    async def aopen(self) -> None:
        self._task = asyncio.create_task(self._run(), name=f"mqtt-link-{self.sysid}")

    async def aclose(self) -> None:
        self._queue.put_nowait(None)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    # -- internals --------------------------------------------------------------
    async def _send(self, topic: str, payload: bytes, qos: int) -> None:
        client = self._client
        if client is None:
            return  # never block the agent: the GCS re-sends what it needs
        try:
            async with asyncio.timeout(self._send_timeout):
                await client.publish(topic, payload, qos)
        except (aiomqtt.MqttError, TimeoutError) as exc:
            log.debug("dropped %s: %s", topic, exc)

    async def _run(self) -> None:
        backoff = 0.2
        me = Topics.vehicle
        while True:
            try:
                async with aiomqtt.Client(
                    self.host,
                    self.port,
                    username=self._auth[0],
                    password=self._auth[1],
                    identifier=f"skyform-agent-{self.sysid}",
                    clean_session=False,
                    keepalive=10,
                    timeout=5,
                    will=aiomqtt.Will(
                        me(self.sysid, "presence"),
                        Presence(online=False, sysid=self.sysid).encode(),
                        1,
                        True,
                    ),
                    tls_params=aiomqtt.TLSParameters(ca_certs=self._ca_file) if self._tls else None,
                ) as client:
                    await client.subscribe(
                        [
                            (me(self.sysid, "cmd"), QOS["cmd"]),
                            (me(self.sysid, "assign"), 1),
                            (Topics.gcs_presence, QOS["presence"]),
                        ]
                    )
                    if self._show_topic is not None:
                        await client.subscribe(self._show_topic, 1)
                    await client.publish(
                        me(self.sysid, "presence"),
                        Presence(online=True, sysid=self.sysid).encode(),
                        1,
                        retain=True,
                    )
                    self._client = client
                    self.connects += 1
                    backoff = 0.2
                    async for msg in client.messages:
                        await self._on_message(client, str(msg.topic), msg.payload)
            except aiomqtt.MqttError as exc:
                task = asyncio.current_task()
                if task is not None and task.cancelling():
                    # Cancelled (the agent stops): aiomqtt's disconnect timed out waiting for
                    # the broker and raised MqttError in place of the CancelledError. Swallowing
                    # it here reconnected forever, and the agent's exit hung on this task.
                    raise asyncio.CancelledError from exc
                log.info("agent %d: broker lost (%s); retrying in %.1f s", self.sysid, exc, backoff)
            finally:
                self._client = None
                self.gcs_online = None  # the retained presence comes again on resubscribe
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, 5.0)

    async def _on_message(self, client: aiomqtt.Client, topic: str, payload: object) -> None:
        if not isinstance(payload, bytes | bytearray):
            return
        if self._opener is not None and payload and topic.endswith(("/cmd", "/assign")):
            try:
                payload = self._opener.open(topic, bytes(payload), self._now())
            except SealError as exc:
                self.refused[exc.reason] = self.refused.get(exc.reason, 0) + 1
                log.warning("agent %d: refused a message on %s: %s", self.sysid, topic, exc)
                return
        try:
            if topic == Topics.gcs_presence:
                # an empty payload clears the retained flag: no GCS is there to say online
                self.gcs_online = bool(payload) and Presence.model_validate_json(payload).online
            elif topic.endswith("/cmd"):
                await self._on_command(Command.model_validate_json(payload))
            elif topic.endswith("/assign"):
                await self._on_assign(client, payload)
            elif topic == self._show_topic and payload:
                if self._opener is not None and not self._digest_ok(bytes(payload)):
                    return
                await self._on_show(ShowBlob.model_validate_json(payload))
        except ValueError as exc:  # pydantic's ValidationError is one
            log.warning("agent %d: bad message on %s: %s", self.sysid, topic, exc)

    def _digest_ok(self, payload: bytes) -> bool:
        """Whether the show in ``payload`` hashes to the digest it claims (the SHA-256 of
        the bytes the GCS hashed): a load then takes it only when that digest is the one
        its sealed assignment names."""
        parts = show_blob_parts(payload)
        if parts is None or show_digest(parts[2]) != parts[1]:
            self.refused["show digest"] = self.refused.get("show digest", 0) + 1
            log.warning("agent %d: refused a show whose digest is not the assigned one", self.sysid)
            return False
        return True

    def _neighbour_key(self, a: Assignment) -> bytes:
        key = bytes.fromhex(a.neighbour_key)
        if a.key_wrapped and self._opener is not None:
            return unwrap_key(self._opener.key, a.id, key)
        return key

    async def _repeat(self, ack_id: str) -> bool:
        """Answer a repeat of an id already handled; True if it was one."""
        if ack_id in self._done:
            ok, detail = self._done[ack_id]
            await self.ack(ack_id, ok, detail)
            return True
        return ack_id in self._seen

    async def _on_command(self, c: Command) -> None:
        if await self._repeat(c.id):
            return
        self._seen.add(c.id)
        if c.expired(self._now(), self.clock_bound_s):
            # queued by the broker while we were offline, or held up past the GCS's
            # deadline: the GCS no longer waits for it, and a stale start or land must
            # not fire now
            log.warning("agent %d: command %s (%s) expired; ignored", self.sysid, c.id, c.kind)
            await self.ack(c.id, False, "expired")
            return
        if c.kind == "start":
            if c.at_utc is None:
                await self.ack(c.id, False, "start without at_utc")
                return
            loaded = self._loaded[0] if self._loaded else None
            if c.show_id is not None and c.show_id != loaded:
                # A start names the show it starts: never fly another one (a GCS whose
                # load every vehicle refused believed the new show loaded).
                await self.ack(c.id, False, f"start of show {c.show_id}, loaded: {loaded}")
                return
            self._queue.put_nowait(StartAt(c.id, c.at_utc))
        else:
            cmd: GroundCommand
            if c.kind == "hold":
                cmd = Hold(c.id)
            elif c.kind == "land":
                cmd = Land(c.id)
            elif c.kind == "rtl":
                cmd = Rtl(c.id)
            else:
                cmd = Abort(c.id)
            self._queue.put_nowait(cmd)

    async def _on_assign(self, client: aiomqtt.Client, payload: bytes | bytearray) -> None:
        if not payload:
            self._assignment = None
            return
        a = Assignment.model_validate_json(payload)
        if a.sysid != self.sysid or await self._repeat(a.id):
            return
        if a.key_wrapped and self._opener is None:
            await self.ack(a.id, False, "neighbour key wrapped: run the agent with --credentials")
            return
        if self._loaded == (a.show_id, a.sha256, a.slot, a.neighbour_key):
            self._assignment = a
            self._seen.add(a.id)  # or the retained show that follows queued a second load
            await self.ack(a.id, True, "already loaded")
            return
        self._assignment = a
        topic = Topics.show(a.show_id)
        if topic != self._show_topic:
            if self._show_topic is not None:
                await client.unsubscribe(self._show_topic)
            self._show_topic = topic
            await client.subscribe(topic, 1)  # the retained show arrives next
        elif self._blob is not None:
            await self._on_show(self._blob)

    _blob: ShowBlob | None = None

    async def _on_show(self, blob: ShowBlob) -> None:
        self._blob = blob
        a = self._assignment
        if a is None or blob.show_id != a.show_id or a.id in self._seen:
            return
        if blob.sha256 != a.sha256:
            return  # an older copy; the matching one follows
        self._seen.add(a.id)
        self._queue.put_nowait(
            LoadShow(
                command_id=a.id,
                show_json=json.dumps(blob.show),
                slot=a.slot,
                neighbour_key=self._neighbour_key(a),
                show_id=show_number(a.show_id),
            )
        )
