"""MAVLink telemetry logs (``.tlog``): each packet prefixed by its 8-byte big-endian UTC µs.

That is the format pymavlink's ``mavutil.mavlink_connection(path)``, mavlogdump and
MAVExplorer read. Writes go to a buffered :class:`~companion.log_file.LogFile` (no fsync
in the control loop; a full disk drops the log, never the link).
"""

from __future__ import annotations

import struct
from pathlib import Path

from companion.log_file import LogFile

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: Path) -> None:
        self._file = LogFile(path, "tlog")
        self.path = path

    def write(self, packet: bytes, unix_s: float) -> None:
        """One packet as sent or received at ``unix_s`` [s, UTC]."""
        self._file.write(_STAMP.pack(int(unix_s * 1e6)) + packet)

    def close(self) -> None:
        self._file.close()
