"""The request/answer bookkeeping both autopilot back ends share: parameters and TIMESYNC.

Each back end sends the messages its own way (pymavlink frames, MAVSDK's
MavlinkDirect) and hands the answers in; what is waited on, resent and matched is here.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

__all__ = ["PARAM_TIMEOUT_S", "PARAM_TYPE_REAL32", "ParamClient", "TimesyncRequests"]

PARAM_TIMEOUT_S = 0.7  # one PARAM_REQUEST_READ / PARAM_SET round, then asked again
PARAM_TYPE_REAL32 = 9  # MAV_PARAM_TYPE_REAL32: a parameter whose type was never reported
TIMESYNC_KEPT = 8  # requests remembered for their answer


class ParamClient:
    """Reads and writes parameters over ``request_read(name)`` (PARAM_REQUEST_READ) and
    ``send_set(name, value, param_type)`` (PARAM_SET); :meth:`on_value` takes each
    PARAM_VALUE the autopilot sends."""

    def __init__(
        self,
        request_read: Callable[[str], None],
        send_set: Callable[[str, float, int], None],
    ) -> None:
        self._request_read = request_read
        self._send_set = send_set
        self._pending: dict[str, asyncio.Future[float]] = {}
        self.types: dict[str, int] = {}  # name → MAV_PARAM_TYPE, as last reported

    def on_value(self, name: str, value: float, param_type: int) -> None:
        """One PARAM_VALUE: ``name``'s ``value`` [its own units], of MAV_PARAM_TYPE
        ``param_type``."""
        self.types[name] = param_type
        fut = self._pending.get(name)
        if fut is not None and not fut.done():
            fut.set_result(value)

    async def read(self, names: list[str]) -> dict[str, float]:
        """PARAM_REQUEST_READ for each name, asked together and again for the missing
        ones (2 rounds of PARAM_TIMEOUT_S): the values [the parameter's own units] of
        those the autopilot answered; a name it does not know is left out."""
        loop = asyncio.get_running_loop()
        got: dict[str, float] = {}
        for _ in range(2):
            missing = [n for n in names if n not in got]
            if not missing:
                break
            futs: dict[str, asyncio.Future[float]] = {n: loop.create_future() for n in missing}
            self._pending.update(futs)
            try:
                for n in missing:
                    self._request_read(n)
                await asyncio.wait(futs.values(), timeout=PARAM_TIMEOUT_S)
            finally:
                for n, f in futs.items():
                    if self._pending.get(n) is f:
                        del self._pending[n]
            got |= {n: f.result() for n, f in futs.items() if f.done()}
        return got

    async def set(self, name: str, value: float) -> bool:
        """PARAM_SET, resent until the autopilot's PARAM_VALUE echoes ``value`` (3 tries);
        True when it did."""
        ptype = self.types.get(name, PARAM_TYPE_REAL32)
        loop = asyncio.get_running_loop()
        for _ in range(3):
            fut: asyncio.Future[float] = loop.create_future()
            self._pending[name] = fut
            try:
                self._send_set(name, value, ptype)
                try:
                    async with asyncio.timeout(PARAM_TIMEOUT_S):
                        echoed = await fut
                except TimeoutError:
                    continue
            finally:
                if self._pending.get(name) is fut:
                    del self._pending[name]
            return math.isclose(echoed, value, rel_tol=1e-5, abs_tol=1e-6)
        return False


class TimesyncRequests:
    """The agent's own TIMESYNC requests: ts1 is the local UTC in ns when sent, which the
    answer echoes (see ``Telemetry.record_timesync``); the last few are remembered."""

    def __init__(self) -> None:
        self._sent: dict[int, float] = {}  # ts1 [ns] → local UTC sent [s]

    def request(self, now: float) -> int:
        """A request sent at local UTC ``now`` [s]: its ts1 [ns]."""
        ts1 = int(now * 1e9)
        self._sent[ts1] = now
        while len(self._sent) > TIMESYNC_KEPT:
            del self._sent[next(iter(self._sent))]
        return ts1

    def answered(self, ts1: int) -> float | None:
        """The local UTC [s] our request ``ts1`` went out at; None when it is not ours
        (or answered already)."""
        return self._sent.pop(ts1, None)
