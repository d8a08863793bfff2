"""Child processes that speak JSON lines on stdin/stdout (SITL, agent workers, broker).

Each child runs ``python -m MODULE`` in its own session (a terminal's Ctrl-C reaches
only the orchestrator, which then lands the fleet and stops the children in order) and
exits by itself when its stdin closes, so an orchestrator killed outright leaves no
orphan behind.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import sys
from typing import Any

from shared.aio import AsyncResource

__all__ = ["Child", "ChildError"]


class ChildError(RuntimeError):
    """A child process died or answered something unexpected (what, which child, why)."""


class Child(AsyncResource):
    """``async with Child("sim.fullstack.sitl_worker", "sitl") as c: await c.send({...})``."""

    def __init__(self, module: str, name: str) -> None:
        self.module = module
        self.name = name
        self.proc: asyncio.subprocess.Process | None = None
        self._lines: asyncio.Queue[dict[str, Any] | None] = asyncio.Queue()
        self._reader: asyncio.Task[None] | None = None
        self.stderr_tail: list[str] = []
        self.cpu_s: float | None = None  # the CPU time the child reported
        self.status: dict[str, Any] = {}  # the newest {"status": ...} the child sent
        self._err_reader: asyncio.Task[None] | None = None

    async def aopen(self) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            self.module,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
            env=env,
            start_new_session=True,
            limit=64 * 1024 * 1024,
        )
        self._reader = asyncio.create_task(self._read(), name=f"{self.name}-stdout")
        self._err_reader = asyncio.create_task(self._read_err(), name=f"{self.name}-stderr")

    async def aclose(self) -> None:
        await self.close()

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.returncode is None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    async def _read(self) -> None:
        assert self.proc is not None
        assert self.proc.stdout is not None
        async for raw in self.proc.stdout:
            line = raw.decode().strip()
            if line.startswith("{"):
                msg = json.loads(line)
                if "status" in msg:  # periodic state: keep the newest, queue nothing
                    self.status = msg["status"]
                else:
                    self._lines.put_nowait(msg)
        self._lines.put_nowait(None)

    async def _read_err(self) -> None:
        assert self.proc is not None
        assert self.proc.stderr is not None
        async for raw in self.proc.stderr:
            self.stderr_tail.append(raw.decode(errors="replace").rstrip())
            del self.stderr_tail[:-40]

    async def send(self, msg: dict[str, Any]) -> None:
        assert self.proc is not None
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write((json.dumps(msg) + "\n").encode())
            await self.proc.stdin.drain()
        except (BrokenPipeError, ConnectionResetError):
            raise ChildError(f"{self.name} is gone: {self._why()}") from None

    async def expect(self, key: str, timeout_s: float = 30.0) -> Any:
        """The next message carrying ``key`` (others are skipped); ChildError if it dies."""
        async with asyncio.timeout(timeout_s):
            while True:
                msg = await self._lines.get()
                if msg is None:
                    raise ChildError(f"{self.name} exited: {self._why()}")
                if "error" in msg:
                    raise ChildError(f"{self.name}: {msg['error']}")
                if key in msg:
                    return msg[key]

    def _why(self) -> str:
        return " | ".join(self.stderr_tail[-6:]) or "no output"

    async def close(self, grace_s: float = 5.0) -> None:
        """Close stdin (the child's cue to exit), then terminate, then kill."""
        p = self.proc
        if p is None:
            return
        if p.stdin is not None and not p.stdin.is_closing():
            p.stdin.close()
        if p.returncode is None:
            try:
                await asyncio.wait_for(p.wait(), grace_s)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    p.terminate()
                try:
                    await asyncio.wait_for(p.wait(), 2.0)
                except TimeoutError:
                    with contextlib.suppress(ProcessLookupError):
                        p.kill()
                    await p.wait()
        for t in (self._reader, self._err_reader):
            if t is not None:
                t.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await t
