"""What the GCS knows about each vehicle, folded from telemetry (pure, clock injected)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel
from pydantic_core import to_json

from shared.fleet_protocol import READY_STATES, Telemetry

__all__ = ["FleetRegistry", "VehicleView"]


class VehicleView(BaseModel):
    sysid: int
    state: str
    online: bool
    show_id: str | None
    slot: int | None
    pos: tuple[float, float, float] | None
    battery: float | None
    clock_offset_ms: float | None
    link_quality: float | None
    preflight_ok: bool
    led: tuple[int, int, int] | None = None
    """live LED colour (r, g, b), None from agents that do not report it"""
    geo: tuple[float, float, float] | None = None
    """latitude, longitude [deg], altitude AMSL [m] from the vehicle's autopilot"""
    sampled_utc: float | None = None
    """UTC seconds (the agent's clock, which its show runs on) its position was sampled at"""
    last_seen: float
    """GCS UTC seconds of the last message"""
    age_s: float


@dataclass
class _Entry:
    tel: Telemetry
    last_seen: float
    online: bool = True


class FleetRegistry:
    def __init__(
        self, now: Callable[[], float], stale_s: float = 3.0, json_max_age_s: float = 0.2
    ) -> None:
        self._now = now
        self._stale = stale_s
        self._v: dict[int, _Entry] = {}
        self.ingested = 0
        self.json_max_age_s = json_max_age_s
        self.json_refresher = False
        """set while something calls :meth:`rebuild_json_steps` every ``json_max_age_s``:
        then a read serves a body up to 3 x ``json_max_age_s`` old rather than build one"""
        self.json_read_at = float("-inf")
        """when :meth:`fleet_json` was last called (a refresher idles without readers)"""
        self._json: bytes = b"[]"
        self._json_at = float("-inf")
        self._gen = 0  # bumped when a vehicle appears or its presence changes
        self._json_gen = -1

    def telemetry(self, tel: Telemetry) -> None:
        self.telemetry_batch([tel])

    def telemetry_batch(self, tels: list[Telemetry]) -> None:
        """Fold validated samples in (one clock read for the batch; no I/O)."""
        now = self._now()
        v = self._v
        for tel in tels:
            e = v.get(tel.sysid)
            if e is None:
                v[tel.sysid] = _Entry(tel, now)
                self._gen += 1  # a new vehicle shows up at once
            else:
                e.tel, e.last_seen, e.online = tel, now, True
        self.ingested += len(tels)

    def presence(self, sysid: int, online: bool) -> None:
        e = self._v.get(sysid)
        if e is not None:
            e.online = online
            self._gen += 1

    def fleet_json(self) -> bytes:
        """``views()`` as JSON bytes, rebuilt at most every ``json_max_age_s`` (a few Hz):
        GET /fleet and the telemetry socket serve this instead of serialising every
        vehicle per request. A new vehicle or a presence change rebuilds it at once.
        With a refresher running (:attr:`json_refresher`) the body is rebuilt off the
        request path and a read only builds one itself when the refresher fell behind."""
        now = self._now()
        self.json_read_at = now
        limit = self.json_max_age_s * (3.0 if self.json_refresher else 1.0)
        if self._json_gen != self._gen or now - self._json_at >= limit:
            for _ in self.rebuild_json_steps(1 << 30):
                pass
        return self._json

    def json_due_in(self, read_within_s: float) -> float | None:
        """Seconds until the cached body is ``json_max_age_s`` old (0.0: due or out of
        date now); None when nobody read it in the last ``read_within_s``."""
        now = self._now()
        if now - self.json_read_at > read_within_s:
            return None
        if self._json_gen != self._gen:
            return 0.0
        return max(0.0, self.json_max_age_s - (now - self._json_at))

    def rebuild_json_steps(self, chunk: int = 100) -> Iterator[None]:
        """Rebuild the cached body, yielding after every ``chunk`` vehicles (so an event
        loop can serve other work between slices); the new body replaces the old one
        when the last slice is done, and ``age_s``/``online`` are as of each slice."""
        gen, v = self._gen, self._v
        sysids = sorted(v)
        parts: list[bytes] = []
        at = self._now()
        for i in range(0, len(sysids), chunk):
            now = self._now()
            rows = []
            for s in sysids[i : i + chunk]:
                e = v.get(s)
                if e is None:
                    continue
                rows.append(self._row(s, e, now))
            if rows:
                parts.append(to_json(rows)[1:-1])
            if i + chunk < len(sysids):
                yield
        self._json, self._json_at, self._json_gen = b"[" + b",".join(parts) + b"]", at, gen

    def sysids(self, seen_within_s: float | None = None) -> list[int]:
        """Every vehicle seen, or those heard from in the last ``seen_within_s``."""
        if seen_within_s is None:
            return sorted(self._v)
        since = self._now() - seen_within_s
        return sorted(s for s, e in self._v.items() if e.last_seen >= since)

    def get(self, sysid: int) -> VehicleView | None:
        e = self._v.get(sysid)
        return None if e is None else self._view(sysid, e, self._now())

    def views(self) -> list[VehicleView]:
        now = self._now()
        return [self._view(s, self._v[s], now) for s in sorted(self._v)]

    def _view(self, sysid: int, e: _Entry, now: float) -> VehicleView:
        return VehicleView(**self._row(sysid, e, now))

    def _row(self, sysid: int, e: _Entry, now: float) -> dict[str, Any]:
        """One vehicle's :class:`VehicleView` fields as of ``now`` (the JSON body's row)."""
        t = e.tel
        age = max(0.0, now - e.last_seen)
        return {
            "sysid": sysid,
            "state": t.state,
            "online": e.online and age < self._stale,
            "show_id": t.show_id,
            "slot": t.slot,
            "pos": t.pos,
            "battery": t.battery,
            "clock_offset_ms": t.clock_offset_ms,
            "link_quality": t.link_quality,
            "preflight_ok": t.preflight_ok,
            "led": t.led,
            "geo": t.geo,
            "sampled_utc": t.t,
            "last_seen": e.last_seen,
            "age_s": age,
        }

    def not_ready(
        self,
        sysids: list[int],
        show_id: str,
        clock_bound_ms: float,
        slots: Mapping[int, int] | None = None,
        assign_ids: Mapping[int, str] | None = None,
    ) -> dict[int, str]:
        """Why each of ``sysids`` may not start ``show_id`` (empty when all may).

        ``slots`` (sysid → slot of the plan): a vehicle must report that slot, or after a
        re-load it missed two vehicles would fly one slot. ``assign_ids`` (sysid → ack id
        of its current assignment): a vehicle that reports an assignment id must report
        that one (a re-load with the same slots but a new neighbour key it missed);
        agents that predate the field report none and are checked by slot only."""
        out: dict[int, str] = {}
        now = self._now()
        for s in sysids:
            e = self._v.get(s)
            if e is None:
                out[s] = "never seen"
                continue
            t = e.tel
            if not e.online or now - e.last_seen >= self._stale:
                out[s] = f"silent for {now - e.last_seen:.1f} s"
            elif t.show_id != show_id:
                out[s] = f"has show {t.show_id!r}, not {show_id!r}"
            elif slots is not None and t.slot != slots.get(s):
                out[s] = f"reports slot {t.slot}, not its assigned slot {slots.get(s)}"
            elif (
                assign_ids is not None
                and t.assign_id is not None
                and t.assign_id != assign_ids.get(s)
            ):
                out[s] = "has not loaded its current assignment (still flies an earlier one)"
            elif not t.preflight_ok:
                why = t.preflight or "checks not passed"  # agents that do not say which
                out[s] = f"pre-flight: {why}"
            elif (clock := _clock_beyond(t, clock_bound_ms)) is not None:
                out[s] = clock
            elif t.state not in READY_STATES:
                out[s] = f"state {t.state!r}, not one of {sorted(READY_STATES)}"
        return out


def _clock_beyond(t: Telemetry, bound_ms: float) -> str | None:
    """Why the agent's clock offset fails the start's bound, or None. The reference may
    lag by what the agent allows for its autopilot (ArduPilot's GNSS time, which lags
    UTC by ~190 ms): the bound is -bound_ms .. bound_ms + that."""
    off = t.clock_offset_ms
    lag = t.clock_lag_allowed_ms or 0.0
    if off is None:
        return "clock offset unknown"
    if off > bound_ms + lag or off < -bound_ms:
        allowed = f" (+{lag:g} ms of its autopilot's GNSS-time lag)" if lag else ""
        return f"clock offset {off:.0f} ms beyond ±{bound_ms:g} ms{allowed}"
    return None
