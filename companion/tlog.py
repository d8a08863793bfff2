"""MAVLink telemetry logs (``.tlog``): each packet prefixed by its 8-byte big-endian UTC µs.

That is the format pymavlink's ``mavutil.mavlink_connection(path)``, mavlogdump and
MAVExplorer read. Writes go to a buffered file (no fsync in the control loop).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f: BinaryIO | None = path.open("wb", buffering=256 * 1024)

    def write(self, packet: bytes, unix_s: float) -> None:
        if self._f is not None:
            self._f.write(_STAMP.pack(int(unix_s * 1e6)) + packet)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
