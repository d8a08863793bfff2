"""The compact control log (CSV) and loop-timing statistics."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np

from companion.log_file import LogFile

__all__ = ["ControlLog", "LoopStats"]

# clock_offset_ms: system clock minus autopilot clock (empty while unknown).
HEADER = (
    "t,phase,x,y,z,vx,vy,vz,nbrs,w_px,w_py,w_pz,w_vx,w_vy,w_vz,cmd_vx,cmd_vy,cmd_vz,jitter_ms,"
    "clock_offset_ms\n"
)


class LoopStats:
    """Deadline jitter (wall) and CPU (this thread's) per tick over the last ``keep`` ticks [s]."""

    def __init__(self, keep: int = 3000) -> None:
        self._jit: deque[float] = deque(maxlen=keep)
        self._cpu: deque[float] = deque(maxlen=keep)
        self.skipped = 0  # times the loop fell > 5 periods behind and skipped ahead
        self.skipped_ticks = 0  # deadlines those skips passed over (no tick ran for them)
        self.last_jitter = 0.0
        self._count = 0
        self._p99: tuple[int, float | None] = (-1, None)  # (count when computed, value)

    def jitter(self, s: float) -> None:
        self.last_jitter = s
        self._jit.append(s)
        self._count += 1

    def skip(self, ticks: int) -> None:
        """The loop fell behind and jumps over ``ticks`` deadlines (each one missed)."""
        self.skipped += 1
        self.skipped_ticks += ticks

    def cpu(self, s: float) -> None:
        self._cpu.append(s)

    def p99_ms(self, every: int = 50) -> float | None:
        """p99 lateness [ms], recomputed once per ``every`` ticks (a percentile over
        3000 samples costs more than a control tick; the status reports it at 2 Hz)."""
        n, value = self._p99
        if value is None or self._count - n >= every:
            value = float(np.percentile(self._jit, 99) * 1e3) if self._jit else None
            self._p99 = (self._count, value)
        return value

    def summary(self) -> dict[str, float]:
        j = np.asarray(self._jit) * 1e3
        c = np.asarray(self._cpu) * 1e3
        if not j.size:
            return {}
        return {
            "jitter_p50_ms": float(np.percentile(j, 50)),
            "jitter_p99_ms": float(np.percentile(j, 99)),
            "cpu_p50_ms": float(np.percentile(c, 50)) if c.size else 0.0,
            "cpu_p99_ms": float(np.percentile(c, 99)) if c.size else 0.0,
            "skipped": float(self.skipped),
            "skipped_ticks": float(self.skipped_ticks),
        }


_N_EST = 6  # w_px … w_vz


class ControlLog:
    """One CSV row per control step, written through a :class:`LogFile` (a full disk
    drops the log; the tick that writes it flies on)."""

    def __init__(self, path: Path) -> None:
        self._file = LogFile(path, "control log")
        self.path = path
        self._file.write(HEADER.encode())

    def row(
        self, t: float, phase: str, pos: np.ndarray, vel: np.ndarray, nbrs: int,
        est: np.ndarray, cmd: np.ndarray, jitter: float, clock_offset: float | None = None,
    ) -> None:  # fmt: skip
        """One control step: show time [s], state [m, m/s], jitter and offset [s]."""
        if not self._file.open:
            return
        vals = [*pos, *vel]
        nums = ",".join(f"{v:.3f}" for v in vals)
        # Six estimate columns whatever the law (a baseline without an observer has
        # none: empty columns, not a row shorter than its header).
        cells = [f"{v:.4f}" for v in est[:_N_EST]]
        e = ",".join(cells + [""] * (_N_EST - len(cells)))
        c = ",".join(f"{v:.3f}" for v in cmd)
        off = "" if clock_offset is None else f"{clock_offset * 1e3:.2f}"
        line = f"{t:.3f},{phase},{nums},{nbrs},{e},{c},{jitter * 1e3:.3f},{off}\n"
        self._file.write(line.encode())

    def close(self) -> None:
        self._file.close()
