"""Acknowledgement tracking: which ack ids are outstanding, resolved as acks arrive."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

from shared.fleet_protocol import Ack

__all__ = ["AckTracker", "Delivery"]


@dataclass
class Delivery:
    """The outcome of sending one message to several vehicles."""

    acked: list[int] = field(default_factory=list)
    refused: dict[int, str] = field(default_factory=dict)
    missing: list[int] = field(default_factory=list)
    cancelled: list[int] = field(default_factory=list)
    """vehicles it stopped being sent to before they answered (a stop command overtook it)"""
    notes: dict[int, str] = field(default_factory=dict)
    """what each vehicle in ``acked`` said with its ack (its detail, "" for none)"""
    attempts: int = 0

    @property
    def complete(self) -> bool:
        return not self.refused and not self.missing and not self.cancelled


class AckTracker:
    def __init__(self) -> None:
        self._waiting: dict[str, asyncio.Future[Ack]] = {}

    def expect(self, ack_id: str) -> asyncio.Future[Ack]:
        fut = self._waiting.get(ack_id)
        if fut is None:
            fut = asyncio.get_running_loop().create_future()
            self._waiting[ack_id] = fut
        return fut

    def resolve(self, ack: Ack) -> None:
        fut = self._waiting.get(ack.id)
        if fut is not None and not fut.done():
            fut.set_result(ack)

    def forget(self, ack_id: str) -> None:
        fut = self._waiting.pop(ack_id, None)
        if fut is not None and not fut.done():
            fut.cancel()

    @property
    def outstanding(self) -> int:
        return sum(1 for f in self._waiting.values() if not f.done())
