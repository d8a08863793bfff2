"""A UDP socket on the event loop with less per-datagram overhead than asyncio's
datagram transport.

asyncio's transport reads one datagram per readiness event, so every datagram costs a
pass of the event loop (an ``epoll`` call, the ready-list walk, a handle run). An agent
receives its position stream plus a packet per neighbour per tick, sends a setpoint
plus a packet per neighbour, and shares its process with dozens of other agents: here
one readable event drains what is queued (up to ``batch`` datagrams) and sends go
straight to the socket. Errors behave as the transport's: a full send buffer drops the
datagram (counted), ICMP errors (a peer not there yet) are ignored.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable
from typing import Any

__all__ = ["Addr", "UdpSocket", "resolve_ipv4"]

Addr = tuple[str, int]


def resolve_ipv4(host: str, port: int) -> Addr:
    """``(host, port)`` with the host as the IPv4 address a UDP socket sends to, looked up
    once, here: a name handed to ``sendto`` is looked up again on every datagram (a
    blocking DNS query), and one that does not resolve is dropped there in silence.
    OSError (``socket.gaierror``) when it does not resolve. Blocking: call it before the
    event loop runs, or through ``asyncio.to_thread``."""
    infos = socket.getaddrinfo(host, port, family=socket.AF_INET, type=socket.SOCK_DGRAM)
    if not infos:
        raise OSError(f"{host} has no IPv4 address")
    addr = infos[0][4]
    return str(addr[0]), int(addr[1])


class UdpSocket:
    """``UdpSocket.bind(host, port, on_data)``; ``on_data(data, addr)`` per datagram."""

    def __init__(
        self, sock: socket.socket, on_data: Callable[[bytes, Addr], None], batch: int = 64
    ) -> None:
        sock.setblocking(False)
        self.sock = sock
        self.on_data = on_data
        self.batch = batch
        self.dropped = 0  # sends refused by a full socket buffer
        self._loop = asyncio.get_running_loop()
        self._fd = sock.fileno()
        self._loop.add_reader(self._fd, self._ready)

    @classmethod
    def bind(cls, host: str, port: int, on_data: Callable[[bytes, Addr], None]) -> UdpSocket:
        """A socket bound to ``host:port`` (0: the OS picks); OSError when it is taken."""
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError:
            sock.close()
            raise
        return cls(sock, on_data)

    def _ready(self) -> None:
        recv = self.sock.recvfrom
        for _ in range(self.batch):
            try:
                data, addr = recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP unreachable from a peer not (yet) there: keep reading
                continue
            self.on_data(data, (addr[0], addr[1]))

    def sendto(self, data: bytes, addr: Addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except (BlockingIOError, InterruptedError):
            self.dropped += 1
        except OSError:  # the peer is not there (ICMP reported on this send): UDP drops it
            pass

    def get_extra_info(self, name: str) -> Any:
        """As the asyncio transport: ``"sockname"``, ``"socket"``."""
        if name == "sockname":
            return self.sock.getsockname()
        if name == "socket":
            return self.sock
        return None

    def is_closing(self) -> bool:
        return self._fd < 0

    def close(self) -> None:
        if self._fd >= 0:
            self._loop.remove_reader(self._fd)
            self._fd = -1
            self.sock.close()
