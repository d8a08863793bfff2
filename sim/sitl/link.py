"""Asyncio UDP transport for one MAVLink link of one vehicle.

A :class:`MavlinkEndpoint` binds a local port, learns its peers from who sends to
it ("answer the sender", as PX4 SITL does) and optionally pushes to a fixed peer
(``--gcs-out``). Each endpoint has its own pymavlink codec, so sequence numbers
are per link like a real autopilot's channels. Optional MAVLink 2 signing.

What reaches pymavlink is bounded: a datagram that is not whole MAVLink frames by their
headers is refused unparsed (:func:`~shared.mavlink_frame.frames_fit`), datagrams from
senders not among the peers are rate-limited together (``UNKNOWN_RATE_HZ``), and a new
sender takes a place in the full peer table only from a peer silent ``PEER_IDLE_S``: a
flood from spoofed source ports neither fills a core nor pushes a client out.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from shared.mavlink_dialect import mav
from shared.mavlink_frame import frames_fit, parse_datagram
from shared.net.udp import Addr, UdpSocket
from shared.rate_limit import TokenBucket
from sim.sitl.inbound import decode_setpoint_frame
from sim.sitl.telemetry import WireMessage

__all__ = ["Addr", "MavlinkEndpoint", "open_endpoint"]

MAX_PEERS = 8
PEER_IDLE_S = 5.0  # a peer silent this long [s] gives its place to a new sender
UNKNOWN_RATE_HZ = 50.0  # datagrams a second from senders not among the peers, all together
_SIGNING_EPOCH = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps count from here


class MavlinkEndpoint:
    """One UDP MAVLink link. ``on_message(msg, addr)`` gets every decoded message: a
    pymavlink message, or a :class:`~sim.sitl.inbound.SetpointIn` already typed for the
    setpoint stream (decoded by hand, unsigned links only)."""

    def __init__(
        self,
        sysid: int,
        on_message: Callable[[Any, Addr], None],
        push_to: Addr | None = None,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        self.codec: Any = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.codec.robust_parsing = True
        self._on_message = on_message
        self._peers: dict[Addr, float] = {}
        self._push = push_to
        self.transport: UdpSocket | None = None
        self.received = 0
        self.sent = 0
        self.rejected = 0
        self.throttled = 0  # datagrams from unknown senders over UNKNOWN_RATE_HZ
        self._unknown = TokenBucket(UNKNOWN_RATE_HZ, UNKNOWN_RATE_HZ)
        self._signed = signing_key is not None  # unsigned frames must reach pymavlink's check
        if signing_key is not None:
            sg = self.codec.signing
            sg.secret_key = signing_key
            sg.sign_outgoing = True
            sg.link_id = link_id
            sg.timestamp = int((max(time.time(), _SIGNING_EPOCH) - _SIGNING_EPOCH) * 1e5)

    # receiving -------------------------------------------------------------------------------

    def connection_made(self, transport: UdpSocket) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Addr) -> None:
        addr = (addr[0], addr[1])
        now = time.monotonic()
        if addr not in self._peers and addr != self._push and not self._unknown.take(now):
            self.throttled += 1
            return
        if not self._signed:
            sp = decode_setpoint_frame(data)  # the setpoint stream, without pymavlink
            if sp is not None:
                self.received += 1
                self._remember(addr, now)
                self._on_message(sp, addr)
                return
        if not frames_fit(data):
            self.rejected += 1
            return
        try:
            msgs = parse_datagram(self.codec, data)
        except mav.MAVError:
            self.rejected += 1
            return
        if not msgs:
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.rejected += 1
                continue
            self.received += 1
            self._remember(addr, now)
            self._on_message(m, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from a departed peer: nothing to do, UDP is best effort.
        return

    # sending -----------------------------------------------------------------------------------

    def _remember(self, addr: Addr, now: float) -> None:
        peers = self._peers
        if addr not in peers and len(peers) >= MAX_PEERS:
            oldest = min(peers, key=peers.__getitem__)
            if now - peers[oldest] < PEER_IDLE_S:
                return  # answered, but not sent telemetry: every place is in use
            del peers[oldest]
        peers[addr] = now

    @property
    def peers(self) -> list[Addr]:
        out = list(self._peers)
        if self._push is not None and self._push not in self._peers:
            out.append(self._push)
        return out

    @property
    def has_peers(self) -> bool:
        return bool(self._peers) or self._push is not None

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    def encode(self, msg: WireMessage) -> bytes:
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        return buf

    def send(self, msg: WireMessage) -> None:
        """Encode once and send to every peer of this link."""
        if self.transport is None or self.transport.is_closing():
            return
        peers = self.peers
        if not peers:
            return
        buf = self.encode(msg)
        for addr in peers:
            self.transport.sendto(buf, addr)
        self.sent += 1

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


async def open_endpoint(
    host: str,
    port: int,
    sysid: int,
    on_message: Callable[[Any, Addr], None],
    push_to: Addr | None = None,
    signing_key: bytes | None = None,
    link_id: int = 0,
) -> MavlinkEndpoint:
    """Bind ``host:port`` (0: the OS picks) and return the endpoint."""
    proto = MavlinkEndpoint(sysid, on_message, push_to, signing_key, link_id)
    # The agent's drain-per-readable-event socket: a fleet's setpoint streams arrive in
    # bursts (every vehicle's agent each tick), and asyncio's datagram transport would
    # run one pass of the loop per datagram.
    # The handler is looked up per datagram, not bound once: an endpoint's
    # ``datagram_received`` may be replaced on the instance (the FC-link cut tests do).
    proto.connection_made(
        UdpSocket.bind(host, port, lambda data, addr: proto.datagram_received(data, addr))
    )
    return proto
