"""The agent's link to the ground: commands in, state and acknowledgements out.

:class:`GroundLink` is the seam between the companion agent and whatever talks to
the ground control station. The GCS side (``companion/mqtt_link.py``) implements it
over MQTT; :class:`StandaloneLink` implements it without any GCS, from a show file,
a slot and a start time given on the command line.

Commands are small frozen dataclasses; every one carries a ``command_id`` that the
agent answers with :meth:`GroundLink.ack`. Times are UTC seconds since the Unix epoch.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Protocol, runtime_checkable

from shared.aio import AsyncResource

__all__ = [
    "Abort",
    "AgentStatus",
    "CommandQueue",
    "GroundCommand",
    "GroundLink",
    "Hold",
    "Land",
    "LoadShow",
    "Rtl",
    "StandaloneLink",
    "StartAt",
]


@dataclass(frozen=True)
class LoadShow:
    """Load a show: its JSON text, this drone's slot (1..N), the per-show neighbour key."""

    command_id: str
    show_json: str
    slot: int
    neighbour_key: bytes
    show_id: int  # 32-bit id carried in every neighbour packet


@dataclass(frozen=True)
class StartAt:
    """Start the loaded show at ``utc`` (s since the epoch): pre-flight, arm, take off."""

    command_id: str
    utc: float


@dataclass(frozen=True)
class Hold:
    command_id: str


@dataclass(frozen=True)
class Land:
    command_id: str


@dataclass(frozen=True)
class Rtl:
    command_id: str


@dataclass(frozen=True)
class Abort:
    """Stop the show now: land where the drone is (or stay disarmed on the ground)."""

    command_id: str


GroundCommand = LoadShow | StartAt | Hold | Land | Rtl | Abort


@dataclass(frozen=True)
class AgentStatus:
    """What the agent publishes (about 2 Hz): local frame x north, y east, z up [m, m/s]."""

    sysid: int
    slot: int | None
    phase: str  # lifecycle state name, e.g. "show"
    show_time: float | None  # s since show start (negative before), None without a show
    pos: tuple[float, float, float] | None
    vel: tuple[float, float, float] | None
    battery: float | None  # remaining, 0..1
    armed: bool
    fc_link: bool
    clock_offset_s: float | None  # system clock minus autopilot clock
    neighbours_alive: int
    failsafe: str  # "" when none
    loop_jitter_p99_ms: float | None = None
    led: tuple[int, int, int] | None = None  # live LED colour: vehicle's report, else last sent
    geo: tuple[float, float, float] | None = None  # lat, lon [deg], alt AMSL [m]: see Telemetry
    extra: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class GroundLink(Protocol):
    """Commands from the ground, state to the ground. Used as an async context manager.

    ``commands()`` yields commands until the link closes; while the GCS is unreachable
    it simply yields nothing and ``connected`` is False (the agent's lost-GCS policy
    decides what to do). ``publish_state`` and ``ack`` never block for long: a link
    that cannot send drops the message.
    """

    @property
    def connected(self) -> bool: ...

    def commands(self) -> AsyncIterator[GroundCommand]: ...

    async def publish_state(self, status: AgentStatus) -> None: ...

    async def ack(self, command_id: str, ok: bool, detail: str = "") -> None: ...

    async def __aenter__(self) -> GroundLink: ...

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class CommandQueue(AsyncResource):
    """The command side shared by every ground link: a queue the link fills and
    ``commands()`` drains; ``None`` in the queue ends the iteration. ``async with`` opens
    and closes the link (:class:`shared.aio.AsyncResource`)."""

    def __init__(self) -> None:
        self._queue: asyncio.Queue[GroundCommand | None] = asyncio.Queue()

    async def commands(self) -> AsyncIterator[GroundCommand]:
        while True:
            cmd = await self._queue.get()
            if cmd is None:
                return
            yield cmd


class StandaloneLink(CommandQueue):
    """No GCS: the commands come from the command line, acks and states are kept in memory.

    Yields ``LoadShow`` then ``StartAt`` (when given), then any command pushed with
    :meth:`push` (tests use it to inject hold/land/abort).
    """

    def __init__(self, initial: list[GroundCommand] | None = None, keep: int = 100) -> None:
        super().__init__()
        for c in initial or []:
            self._queue.put_nowait(c)
        self.acks: list[tuple[str, bool, str]] = []
        self.states: list[AgentStatus] = []
        self._keep = keep

    @staticmethod
    def for_show(
        show_json: str, slot: int, start_utc: float | None, key: bytes, show_id: int
    ) -> StandaloneLink:
        cmds: list[GroundCommand] = [LoadShow("load", show_json, slot, key, show_id)]
        if start_utc is not None:
            cmds.append(StartAt("start", start_utc))
        return StandaloneLink(cmds)

    @property
    def connected(self) -> bool:
        return True  # nothing to lose: the standalone link is the command line

    def push(self, cmd: GroundCommand) -> None:
        self._queue.put_nowait(cmd)

    def close(self) -> None:
        self._queue.put_nowait(None)

    async def publish_state(self, status: AgentStatus) -> None:
        self.states.append(status)
        del self.states[: -self._keep]

    async def ack(self, command_id: str, ok: bool, detail: str = "") -> None:
        self.acks.append((command_id, ok, detail))

    async def aclose(self) -> None:
        self.close()
