"""MQTT 3.1.1 packets as a broker sends them, and a transport that records what it is given."""

from __future__ import annotations

import asyncio

from gcs.telemetry_in import _frame, _str

__all__ = ["FakeTransport", "publish"]


def publish(topic: str, payload: bytes, qos: int = 0, pid: bytes = b"\x00\x07") -> bytes:
    """One PUBLISH packet (``pid``, the packet id, is sent for QoS 1 and 2 only)."""
    return _frame(0x30 | qos << 1, _str(topic) + (pid if qos else b"") + payload)


class FakeTransport(asyncio.Transport):
    """An asyncio transport that keeps every write in ``written``."""

    def __init__(self) -> None:
        super().__init__()
        self.written: list[bytes] = []

    def write(self, data: bytes | bytearray | memoryview) -> None:
        self.written.append(bytes(data))
