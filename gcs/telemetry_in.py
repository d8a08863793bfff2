"""Telemetry ingest: a dedicated, minimal MQTT 3.1.1 subscriber that decodes in batches.

Telemetry is 5 messages a second from every vehicle (5 000 msg/s for 1 000
vehicles). Going through aiomqtt/paho costs one event-loop wake-up, three
``recv`` calls, a paho ``MQTTMessage``, an aiomqtt ``Message`` and an
``asyncio.Queue`` round trip per message; at that rate that alone used a core.
This subscriber owns a second connection (client id ``{client_id}-tel``, clean
session, QoS 0, subscribed to ``skyform/v1/vehicle/+/telemetry`` only) and
parses whole socket reads at once: every PUBLISH frame in a chunk is split out
in one pass, all payloads of the chunk are validated with a single pydantic
call (a JSON array of the payloads, falling back to one-by-one when anything in
it is bad) and folded into the :class:`~gcs.fleet.FleetRegistry` without a
single ``await``. Reads are at most :data:`READ_BYTES` (16 KiB, ~70 messages,
under a millisecond of work): a backlog that built up while the process was off the
CPU is taken in slices, one per event-loop turn, so an HTTP request waits behind one
slice, not behind a 256 KiB read. Commands, acks, presence and events stay on aiomqtt
(:mod:`gcs.mqtt`), where QoS 1 and the persistent session matter.

The protocol subset: CONNECT (username/password, keepalive), SUBSCRIBE,
PUBLISH QoS 0 in (QoS 1/2 frames are answered with PUBACK/PUBREC so a broker
that upgrades still works), PINGREQ every keepalive/2, DISCONNECT. The
connection reconnects with backoff 0.2 s → 5 s like the main link.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
import struct
import time

from pydantic import TypeAdapter, ValidationError

from gcs.fleet import FleetRegistry
from gcs.settings import BrokerUrl
from shared.fleet_protocol import PREFIX, Telemetry, Topics

__all__ = ["READ_BYTES", "TelemetryIn", "parse_frames"]

log = logging.getLogger("skyform.gcs.telemetry")

_TOPIC_HEAD = f"{PREFIX}/vehicle/".encode()
_TOPIC_TAIL = b"/telemetry"
_BATCH = TypeAdapter(list[Telemetry])
_PUBLISH, _CONNACK, _SUBACK, _PINGRESP = 3, 2, 9, 13
READ_BYTES = 16 * 1024
"""most bytes taken off the socket per event-loop turn"""


def _str(s: str | bytes) -> bytes:
    b = s.encode() if isinstance(s, str) else s
    return struct.pack("!H", len(b)) + b


def _frame(first: int, body: bytes) -> bytes:
    n, out = len(body), bytearray([first])
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out) + body


def connect_packet(
    client_id: str, keepalive: int, username: str | None, password: str | None
) -> bytes:
    flags = 0x02  # clean session
    payload = _str(client_id)
    if username is not None:
        flags |= 0x80
        payload += _str(username)
        if password is not None:
            flags |= 0x40
            payload += _str(password)
    return _frame(0x10, _str("MQTT") + bytes([4, flags]) + struct.pack("!H", keepalive) + payload)


def parse_frames(buf: bytearray) -> tuple[list[tuple[int, bytes, bytes]], int]:
    """Split complete MQTT frames off ``buf``: ([(type, flags|header, body)…], bytes used).

    For PUBLISH the middle item is the raw first byte; the body is topic + payload."""
    out: list[tuple[int, bytes, bytes]] = []
    pos, end = 0, len(buf)
    while pos + 2 <= end:
        first = buf[pos]
        # remaining length: 1..4 bytes, 7 bits each
        n, mult, i = 0, 1, pos + 1
        while True:
            if i >= end:
                return out, pos
            b = buf[i]
            n += (b & 0x7F) * mult
            i += 1
            if not b & 0x80:
                break
            mult <<= 7
            if mult > 1 << 21:
                raise ValueError("malformed remaining length")
        if i + n > end:
            break
        out.append((first >> 4, bytes([first]), bytes(buf[i : i + n])))
        pos = i + n
    return out, pos


class TelemetryIn(asyncio.BufferedProtocol):
    """Runs with :meth:`run` for the app's life; ``subscribed`` is set while the
    subscription is live."""

    def __init__(
        self,
        url: BrokerUrl,
        registry: FleetRegistry,
        client_id: str,
        keepalive: int = 10,
        connect_timeout_s: float = 5.0,
    ) -> None:
        self.url = url
        self.registry = registry
        self.client_id = client_id
        self.keepalive = keepalive
        self.connect_timeout_s = connect_timeout_s
        self.subscribed = asyncio.Event()
        self.bad_messages = 0
        self._warned: set[int] = set()
        """sysids whose dropped telemetry was logged, until one of theirs is taken"""
        self.connects = 0
        self._buf = bytearray()
        self._read = memoryview(bytearray(READ_BYTES))
        self._transport: asyncio.Transport | None = None
        self._lost: asyncio.Future[None] | None = None
        self._connack: asyncio.Future[int] | None = None
        self._suback: asyncio.Future[bool] | None = None
        self._why = ""
        self._rx = 0.0

    # -- asyncio.Protocol -------------------------------------------------------
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self._transport = transport
        self._buf.clear()

    def connection_lost(self, exc: Exception | None) -> None:
        self._transport = None
        self.subscribed.clear()
        self._why = str(exc or "connection closed by the broker")
        # results, not exceptions: nobody may be waiting on these any more
        if self._lost is not None and not self._lost.done():
            self._lost.set_result(None)
        if self._connack is not None and not self._connack.done():
            self._connack.set_result(-1)
        if self._suback is not None and not self._suback.done():
            self._suback.set_result(False)

    def get_buffer(self, sizehint: int) -> memoryview:
        return self._read

    def buffer_updated(self, nbytes: int) -> None:
        self._buf += self._read[:nbytes]
        self._received()

    def data_received(self, data: bytes) -> None:
        """Bytes from the broker (what :meth:`buffer_updated` does, for callers with bytes)."""
        self._buf += data
        self._received()

    def _received(self) -> None:
        self._rx = time.monotonic()
        buf = self._buf
        try:
            frames, used = parse_frames(buf)
        except ValueError:
            log.warning("malformed MQTT frame from broker; reconnecting")
            if self._transport is not None:
                self._transport.abort()
            return
        del buf[:used]
        pubs: list[tuple[int, bytes]] = []
        for kind, first, body in frames:
            if kind == _PUBLISH:
                self._publish(first[0], body, pubs)
            elif kind == _CONNACK and self._connack is not None and not self._connack.done():
                self._connack.set_result(body[1] if len(body) > 1 else 255)
            elif kind == _SUBACK and self._suback is not None and not self._suback.done():
                self._suback.set_result(True)
        if pubs:
            self._ingest(pubs)

    def _publish(self, first: int, body: bytes, pubs: list[tuple[int, bytes]]) -> None:
        tlen = (body[0] << 8) | body[1]
        topic = body[2 : 2 + tlen]
        qos = (first >> 1) & 3
        start = 2 + tlen
        if qos:
            pid = body[start : start + 2]
            start += 2
            if self._transport is not None:  # PUBACK (QoS 1) / PUBREC (QoS 2)
                self._transport.write(bytes([0x40 if qos == 1 else 0x50, 2]) + pid)
        if topic.startswith(_TOPIC_HEAD) and topic.endswith(_TOPIC_TAIL):
            try:
                sysid = int(topic[len(_TOPIC_HEAD) : -len(_TOPIC_TAIL)])
            except ValueError:
                return
            payload = body[start:]
            if payload:
                pubs.append((sysid, payload))

    def _ingest(self, pubs: list[tuple[int, bytes]]) -> None:
        try:
            tels = _BATCH.validate_json(b"[" + b",".join(p for _, p in pubs) + b"]")
        except ValidationError:
            tels = []
        good: list[Telemetry] = []
        if len(tels) == len(pubs):
            good = [t for (sysid, _), t in zip(pubs, tels, strict=True) if t.sysid == sysid]
        else:
            for sysid, p in pubs:  # one bad message must not cost the others
                try:
                    t = Telemetry.model_validate_json(p)
                except ValidationError as exc:
                    self._drop(sysid, f"malformed ({exc.error_count()} errors)")
                    continue
                if t.sysid == sysid:
                    good.append(t)
        kept: list[Telemetry] = []
        for t in good:
            why = t.out_of_range()
            if why is None:
                self._warned.discard(t.sysid)
                kept.append(t)
            else:
                self._drop(t.sysid, why)
        self.registry.telemetry_batch(kept)

    def _drop(self, sysid: int, why: str) -> None:
        """Count a sample not taken; log it once per vehicle until one from it is taken
        (a vehicle repeats itself 5 times a second: one line, not a flood)."""
        self.bad_messages += 1
        if sysid not in self._warned:
            self._warned.add(sysid)
            log.warning("telemetry from sysid %d dropped: %s", sysid, why)

    # -- connection loop --------------------------------------------------------
    async def run(self) -> None:
        backoff = 0.2
        while True:
            try:
                await self._session()
                backoff = 0.2
            except (OSError, ConnectionError, TimeoutError) as exc:
                log.warning("telemetry link %s:%s: %s", self.url.host, self.url.port, exc)
            finally:
                self.subscribed.clear()
                if self._transport is not None:
                    self._transport.abort()
                    self._transport = None
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, 5.0)

    async def _session(self) -> None:
        loop = asyncio.get_running_loop()
        u = self.url
        self._lost = loop.create_future()
        self._connack = loop.create_future()
        self._suback = loop.create_future()
        async with asyncio.timeout(self.connect_timeout_s):
            await loop.create_connection(
                lambda: self,
                u.host,
                u.port,
                ssl=ssl.create_default_context(cafile=u.ca_file) if u.tls else None,
            )
            assert self._transport is not None
            self._transport.write(
                connect_packet(self.client_id, self.keepalive, u.username, u.password)
            )
            rc = await self._connack
            if rc == -1:
                raise ConnectionError(self._why)
            if rc != 0:
                raise ConnectionError(f"broker refused the telemetry connection (rc {rc})")
            topic = Topics.all_vehicles("telemetry").encode()
            self._transport.write(_frame(0x82, b"\x00\x01" + _str(topic) + b"\x00"))
            if not await self._suback:
                raise ConnectionError(self._why)
        self.connects += 1
        self.subscribed.set()
        self._rx = time.monotonic()
        lost = self._lost
        try:
            while True:
                done, _ = await asyncio.wait([lost], timeout=self.keepalive / 2)
                if done:
                    raise ConnectionError(self._why)
                if time.monotonic() - self._rx > 1.5 * self.keepalive:
                    raise TimeoutError("no data from the broker for 1.5 x keepalive")
                if self._transport is not None:
                    self._transport.write(b"\xc0\x00")  # PINGREQ
        except asyncio.CancelledError:
            if self._transport is not None:
                with contextlib.suppress(Exception):
                    self._transport.write(b"\xe0\x00")  # DISCONNECT
            raise
