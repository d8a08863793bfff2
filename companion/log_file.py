"""A log file that a full or failing disk cannot turn into a crash.

Its writes sit in the control tick and in the autopilot link's send and receive
paths: an ``OSError`` raised there in flight stopped the setpoints and ended the
agent. A write that fails logs one error and drops the file; the vehicle flies on.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path
from typing import BinaryIO

__all__ = ["LogFile"]

log = logging.getLogger("skyform.agent")


class LogFile:
    """A buffered binary file at ``path`` (its folder made), written until a write fails.

    ``what`` names the log in the error line ("control log", "tlog")."""

    def __init__(self, path: Path, what: str, buffering: int = 256 * 1024) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.what = what
        self._f: BinaryIO | None = path.open("wb", buffering=buffering)

    @property
    def open(self) -> bool:
        """Whether writes still go to the file."""
        return self._f is not None

    def write(self, data: bytes) -> None:
        if self._f is None:
            return
        try:
            self._f.write(data)
        except OSError as exc:
            log.error("%s %s: %s; not logging from here on", self.what, self.path, _why(exc))
            f, self._f = self._f, None
            with contextlib.suppress(OSError):
                f.close()

    def close(self) -> None:
        if self._f is not None:
            f, self._f = self._f, None
            try:
                f.close()
            except OSError as exc:
                log.error("%s %s: %s on close", self.what, self.path, _why(exc))


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)
