"""The GCS benchmark's load: MQTT publishers of simulated vehicles, GET /fleet
pollers (a minimal socket client and httpx), a bare-socket floor server, a scheduler
probe, a CPU hog and an uploader; each runs in its own process (bench_gcs.py)."""

from __future__ import annotations

import re
import socket
import sys
import time
from multiprocessing.queues import Queue
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.telemetry_in import connect_packet
from shared.fleet_protocol import Telemetry, Topics

TOKEN = "bench-token-0000"
SLICE_S = 0.02
PROBE_S = 0.002


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _wait_until(t: float) -> None:
    while time.time() < t:
        time.sleep(0.001)


def publisher(
    port: int, sysids: list[int], hz: float, seconds: float, start: float, q: Queue[Any]
) -> None:
    """Publish telemetry for ``sysids`` at ``hz`` each from ``start`` for ``seconds``."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.sendall(connect_packet(f"bench-pub-{sysids[0]}", 0, None, None))
    assert sock.recv(4)[:1] == b"\x20"
    topics = {s: Topics.vehicle(s, "telemetry").encode() for s in sysids}
    heads = {s: len(t).to_bytes(2, "big") + t for s, t in topics.items()}
    n_slices = max(1, round(1.0 / hz / SLICE_S))
    slices = [sysids[i::n_slices] for i in range(n_slices)]
    period = 1.0 / hz / n_slices
    sent, k = 0, 0
    _wait_until(start)
    c0 = time.process_time()
    end = start + seconds
    while True:
        due = start + k * period
        if due >= end:
            break
        delay = due - time.time()
        if delay > 0:
            time.sleep(delay)
        out = []
        now = time.time()
        for s in slices[k % n_slices]:
            body = (
                heads[s]
                + Telemetry(
                    sysid=s,
                    t=now,
                    state="idle",
                    pos=(float(s), 0.0, 10.0),
                    battery=0.9,
                    link_quality=1.0,
                    clock_offset_ms=0.0,
                ).encode()
            )
            out.append(b"\x30" + _varint(len(body)) + body)
        sock.sendall(b"".join(out))
        sent += len(out)
        k += 1
    sock.sendall(b"\xe0\x00")
    sock.close()
    q.put(("sent", sent, time.process_time() - c0))


def _raw_get(sock: socket.socket, request: bytes, buf: bytearray) -> tuple[int, int]:
    """One keep-alive GET over a plain socket: (status, body length)."""
    sock.sendall(request)
    del buf[:]
    while (h := buf.find(b"\r\n\r\n")) < 0:
        chunk = sock.recv(262144)
        if not chunk:
            raise ConnectionError("server closed the connection")
        buf += chunk
    head = bytes(buf[:h])
    m = re.search(rb"(?i)\r\ncontent-length: *(\d+)", head)
    assert m is not None, head
    n = int(m.group(1))
    got = len(buf) - h - 4
    while got < n:
        chunk = sock.recv(262144)
        if not chunk:
            raise ConnectionError("server closed the connection")
        got += len(chunk)
    return int(head.split(b" ", 2)[1]), n


def floor_server(lsock: socket.socket) -> None:
    """The floor: a process that only answers GET with a canned body of the size the
    request's ``X-Body`` header asks for (blocking socket, no parsing, no framework).
    Exits when its one client hangs up."""
    conn, _ = lsock.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf, bodies = bytearray(), {}
    while True:
        while (h := buf.find(b"\r\n\r\n")) < 0:
            chunk = conn.recv(65536)
            if not chunk:
                conn.close()
                return
            buf += chunk
        m = re.search(rb"(?i)\r\nx-body: *(\d+)", bytes(buf[:h]))
        n = int(m.group(1)) if m else 0
        del buf[: h + 4]
        if n not in bodies:
            bodies[n] = (
                b"HTTP/1.1 200 OK\r\ncontent-type: application/json\r\n"
                b"content-length: %d\r\n\r\n" % n + b" " * n
            )
        conn.sendall(bodies[n])


def poller(
    port: int, floor_port: int, seconds: float, start: float, interval: float, q: Queue[Any]
) -> None:
    """GET /fleet every ``interval``, taking turns: the GCS with a socket client, the GCS
    with httpx, the floor server with the socket client; for each request
    (wall start, seconds end to end, client CPU seconds, client, sleep overshoot)."""
    import httpx

    rows: list[tuple[float, float, float, str, float]] = []
    request = (
        f"GET /api/v1/fleet HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        f"Authorization: Bearer {TOKEN}\r\nAccept: */*\r\n\r\n"
    ).encode()
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    floor = socket.create_connection(("127.0.0.1", floor_port))
    floor.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    buf = bytearray()
    with httpx.Client(
        base_url=f"http://127.0.0.1:{port}/api/v1",
        headers={"Authorization": f"Bearer {TOKEN}"},
    ) as c:
        _, body_len = _raw_get(sock, request, buf)  # connect and warm every client
        c.get("/fleet")
        floor_req = (
            f"GET /api/v1/fleet HTTP/1.1\r\nHost: 127.0.0.1:{floor_port}\r\n"
            f"Authorization: Bearer {TOKEN}\r\nAccept: */*\r\nX-Body: {body_len}\r\n\r\n"
        ).encode()
        _raw_get(floor, floor_req, buf)
        _wait_until(start)
        c0 = time.process_time()
        end, k, over = start + seconds, 0, 0.0
        while time.time() < end:
            kind = ("socket", "httpx", "floor")[k % 3]
            w, s, cpu = time.time(), time.perf_counter(), time.thread_time()
            if kind == "socket":
                status, n = _raw_get(sock, request, buf)
            elif kind == "floor":
                status, n = _raw_get(floor, floor_req, buf)
            else:
                r = c.get("/fleet")
                status, n = r.status_code, len(r.content)
            dt = time.perf_counter() - s
            rows.append((w, dt, time.thread_time() - cpu, kind, over))
            assert status == 200, status
            if kind != "floor":
                body_len = max(body_len, n)
            k += 1
            s = time.perf_counter()
            time.sleep(interval)
            over = time.perf_counter() - s - interval
        n_vehicles = len(c.get("/fleet").json())
    sock.close()
    floor.close()
    q.put(("lat", rows, n_vehicles, body_len, time.process_time() - c0))


def probe(seconds: float, start: float, q: Queue[Any]) -> None:
    """Sleep ``PROBE_S`` at a time; record how late each wake-up is (wall, seconds)."""
    rows: list[tuple[float, float]] = []
    _wait_until(start)
    end = time.time() + seconds
    while (w := time.time()) < end:
        s = time.perf_counter()
        time.sleep(PROBE_S)
        rows.append((w, time.perf_counter() - s - PROBE_S))
    q.put(("probe", rows))


def hog(stop: Any) -> None:
    """Busy loop until ``stop`` is set: stands in for the other work on a shared machine."""
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def uploader(port: int, data: bytes, q: Queue[Any]) -> None:
    import httpx

    with httpx.Client(headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        s = time.perf_counter()
        r = c.post(f"http://127.0.0.1:{port}/api/v1/shows", content=data, timeout=600)
        q.put(("upload", time.perf_counter() - s, r.status_code))


# -- what runs inside the GCS process ------------------------------------------------------
