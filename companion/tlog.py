"""MAVLink telemetry logs (``.tlog``): each packet prefixed by its 8-byte big-endian UTC µs.

That is the format pymavlink's ``mavutil.mavlink_connection(path)``, mavlogdump and
MAVExplorer read. Writes go to a buffered file (no fsync in the control loop).
"""

from __future__ import annotations

import contextlib
import logging
import struct
from pathlib import Path
from typing import BinaryIO

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")
log = logging.getLogger("skyform.agent")


class TlogWriter:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f: BinaryIO | None = path.open("wb", buffering=256 * 1024)

    def write(self, packet: bytes, unix_s: float) -> None:
        if self._f is not None:
            try:
                self._f.write(_STAMP.pack(int(unix_s * 1e6)) + packet)
            except OSError as exc:
                self._give_up(exc)

    def _give_up(self, exc: OSError) -> None:
        """A log that cannot be written (a full or failing SD card) is dropped, once: its
        writes sit in the link's send and receive paths, and raising there in flight
        stopped the setpoints and ended the agent."""
        log.error("tlog %s: %s; no longer logging", self.path, exc.strerror or exc)
        f, self._f = self._f, None
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()

    def close(self) -> None:
        if self._f is not None:
            f, self._f = self._f, None
            try:
                f.close()
            except OSError as exc:
                log.error("tlog %s: %s on close", self.path, exc.strerror or exc)
