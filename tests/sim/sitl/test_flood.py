"""A flood of large or spoofed datagrams does not cost a client its telemetry (real
loopback UDP, real MAVLink bytes), and the framing check that makes it so."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import pytest

from shared.mavlink_dialect import mav
from shared.mavlink_frame import MAX_FRAME_LEN, frames_fit
from shared.rate_limit import TokenBucket
from sim.sitl import Flavour, FleetConfig, SimFleet
from sim.sitl.link import MAX_PEERS
from tests.support.sitl_client import Client
from tests.support.timing import slow

FLOOD_HZ = 300  # 65 KB datagrams a second: ~4 cores' worth of pymavlink parsing
WINDOW_S = 3.0  # each phase's span [s]
SET_INTERVAL, LOCAL_POSITION_NED = 511, 32


def _hb(codec: mav.MAVLink) -> bytes:
    return bytes(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(codec))


def test_frames_fit_takes_whole_frames_only() -> None:
    hb = _hb(mav.MAVLink(None, 1, 1))
    signer = mav.MAVLink(None, 1, 1)
    signer.signing.secret_key = b"s" * 32
    signer.signing.sign_outgoing = True
    signed = _hb(signer)
    assert len(signed) == len(hb) + 13
    v1 = b"\xfe\x09" + bytes(15)  # MAVLink 1: 6-byte header, 9-byte payload, CRC
    largest = b"\xfd\xff\x01" + bytes(MAX_FRAME_LEN - 3)
    for ok in (hb, signed, v1, hb + signed + v1, largest):
        assert frames_fit(ok)
    for bad in (b"", hb[:-1], hb + b"\x00", b"\x00" + hb, bytes(65000), largest + b"\xfd"):
        assert not frames_fit(bad)


def test_token_bucket() -> None:
    b = TokenBucket(10.0, 2.0)
    assert [b.take(0.0) for _ in range(3)] == [True, True, False]
    assert b.take(0.1)  # one token back after 1 / 10 s
    assert not b.take(0.1)
    assert [b.take(1.0) for _ in range(3)] == [True, True, False]  # at most the burst
    assert b.refused == 3
    with pytest.raises(ValueError, match="burst"):
        TokenBucket(1.0, 0.5)


def _flood(port: int, stop: threading.Event, sent: list[int]) -> None:
    """From 16 source ports: 65 KB of noise at FLOOD_HZ, and each port's heartbeat, a
    valid frame that asks for a place in the peer table."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(16)]
    codec = mav.MAVLink(None, 250, 1)
    junk = bytes(range(256)) * 254  # 65 024 bytes
    try:
        k = 0
        t0 = time.monotonic()
        while not stop.is_set():
            s = socks[k % len(socks)]
            try:
                s.sendto(junk, ("127.0.0.1", port))
                s.sendto(_hb(codec), ("127.0.0.1", port))
            except OSError:
                pass
            k += 1
            sent[0] = k
            time.sleep(max(0.0, t0 + k / FLOOD_HZ - time.monotonic()))
    finally:
        for s in socks:
            s.close()


async def _rate_hz(c: Client, seconds: float) -> float:
    """LOCAL_POSITION_NED messages a second that reach ``c`` over ``seconds`` of wall time,
    ``c`` sending its heartbeat every second as a ground station does."""
    c.pump()
    c.inbox.clear()
    t0 = beat = time.monotonic()
    n = 0
    while time.monotonic() - t0 < seconds:
        await asyncio.sleep(0.01)
        if time.monotonic() - beat >= 1.0:
            c.hello()
            beat = time.monotonic()
        c.pump()
        n += sum(1 for m in c.inbox if m.get_type() == "LOCAL_POSITION_NED")
        c.inbox.clear()
    return n / (time.monotonic() - t0)


@pytest.mark.network
@pytest.mark.timeout(60)
async def test_a_client_keeps_its_telemetry_through_a_datagram_flood() -> None:
    """65 KB datagrams cost 13-16 ms of pymavlink parsing each: about 70 a second filled
    a core and the telemetry stopped; 16 spoofed source ports pushed the client out of
    the 8-place peer table. Measured against the same client's rate just before."""
    cfg = FleetConfig(
        n=1, flavour=Flavour.PX4, base_port=0, gcs_base_port=0, gcs_link=False, ideal=True
    )
    async with SimFleet(cfg) as fleet:
        port = fleet.api_ports[0]
        c = Client(port)
        try:
            c.hello()
            await c.recv("HEARTBEAT", within=5.0)
            assert await c.command(SET_INTERVAL, LOCAL_POSITION_NED, 20_000) == 0  # 50 Hz
            base = await _rate_hz(c, WINDOW_S)
            assert base > 40.0, base
            stop, sent = threading.Event(), [0]
            th = threading.Thread(target=_flood, args=(port, stop, sent), daemon=True)
            th.start()
            try:
                await asyncio.sleep(0.5)  # the spoofed ports have asked for places by now
                flooded = await _rate_hz(c, WINDOW_S)
            finally:
                stop.set()
                await asyncio.to_thread(th.join, 5.0)
            link = fleet.links[0][0]
            assert sent[0] > 0.5 * FLOOD_HZ * WINDOW_S, sent  # the flood did run
            assert flooded >= 0.95 * base, (flooded, base, link.rejected, link.throttled)
            assert ("127.0.0.1", c.sock.getsockname()[1]) in link.peers
            assert len(link.peers) <= MAX_PEERS
            assert link.rejected > 0
            assert link.throttled > 0
        finally:
            c.close()


async def test_the_agents_udp_link_refuses_a_large_datagram_unparsed() -> None:
    """The agent's autopilot link used the same parser: a 65 KB datagram of noise cost
    it 13-16 ms. Over a real socket: refused (counted as bad), the autopilot's frames
    that follow still taken."""
    from companion.autopilot import parse_fc_url
    from companion.pymavlink_fc import PymavlinkAutopilot

    junk = bytes(range(256)) * 254
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fc:
        fc.bind(("127.0.0.1", 0))
        port = fc.getsockname()[1]
        async with PymavlinkAutopilot(parse_fc_url(f"udpout://127.0.0.1:{port}"), 1) as ap:
            here = ("127.0.0.1", ap.local_port)
            t0 = time.process_time()
            async with asyncio.timeout(slow(5.0)):
                for k in range(1, 11):  # one at a time: a socket buffer holds only ~3
                    fc.sendto(junk, here)
                    while ap.bad < k:  # noqa: ASYNC110
                        await asyncio.sleep(0.001)
                cpu_s = time.process_time() - t0
                fc.sendto(_hb(mav.MAVLink(None, 1, 1)), here)
                while ap.received < 1:  # noqa: ASYNC110
                    await asyncio.sleep(0.01)
    assert ap.bad == 10
    assert cpu_s < 0.08, cpu_s  # parsed, the ten took ~0.15 s of CPU


async def test_the_agents_udp_link_parses_a_strangers_flood_at_a_bounded_rate() -> None:
    """Well-formed frames from an address that is not the autopilot's (anyone on the
    network) are parsed at STRANGER_RATE_HZ at the most; the autopilot's own, beside
    them, are all taken."""
    from companion.autopilot import parse_fc_url
    from companion.pymavlink_fc import STRANGER_RATE_HZ, PymavlinkAutopilot

    codec = mav.MAVLink(None, 1, 1)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fc,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        fc.bind(("127.0.0.1", 0))
        port = fc.getsockname()[1]
        async with PymavlinkAutopilot(parse_fc_url(f"udpout://127.0.0.1:{port}"), 1) as ap:
            here = ("127.0.0.1", ap.local_port)
            t0 = time.monotonic()
            for k in range(2000):
                stranger.sendto(_hb(codec), here)
                if k % 100 == 0:
                    fc.sendto(_hb(codec), here)  # the autopilot's, 20 of them
                    await asyncio.sleep(0.001)
            seen, still = -1, 0
            async with asyncio.timeout(slow(5.0)):
                while still < 5:  # until nothing more arrives (a buffer may drop some)
                    now_seen = ap.received + ap.strangers.refused
                    still = still + 1 if now_seen == seen else 0
                    seen = now_seen
                    await asyncio.sleep(0.05)
            span = time.monotonic() - t0
    taken = ap.received - 20
    assert seen > 1000  # the flood did arrive
    assert taken <= STRANGER_RATE_HZ * (1.0 + span) + 1, (taken, span)
