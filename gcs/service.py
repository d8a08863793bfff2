"""The GCS's behaviour, independent of HTTP: upload, load, start, fleet commands, restore."""

from __future__ import annotations

import asyncio
import hashlib
import secrets
import time
from collections import OrderedDict
from collections.abc import Callable, Container, Iterable
from dataclasses import dataclass

from gcs.acks import Delivery
from gcs.admission import Admitted, Finding, admit, finding
from gcs.assign import auto_assign, check_explicit
from gcs.fleet import FleetRegistry, VehicleView
from gcs.mqtt import FleetLink, Outgoing
from gcs.settings import Settings
from gcs.store import FleetPlan, ShowRecord, Store
from shared.command_auth import wrap_key
from shared.errors import Refusal
from shared.fleet_protocol import (
    START_CANCELLED,
    Assignment,
    Command,
    CommandKind,
    Topics,
    encode_show_blob,
    new_ack_id,
    show_digest,
)
from shared.frames import Vec3
from shared.geodesy import GeoOrigin, geodetic_to_local
from shared.show import CompiledShow, compile_show, parse_show

RECENT_S = 60.0
"""A fleet-wide command goes to the assigned vehicles and to every other vehicle heard from
in this long (one silent for longer is gone, and waiting the deadline for it tells nobody
anything); a vehicle's own route reaches any vehicle ever seen."""

__all__ = ["Conflict", "GcsService", "NotFound", "Rejected"]


def _positions_in(cs: CompiledShow, views: Iterable[VehicleView]) -> dict[int, Vec3]:
    """Each online vehicle's position in the show's frame, for the automatic assignment.

    A vehicle's geodetic fix placed through the show's origin (and turned by its heading)
    where both exist: that is all an idle agent knows before a show gives it a frame.
    Otherwise the position it reports, which is in the frame of the show it has loaded
    (a fleet without geodetic fixes, e.g. a local-frame simulation, shares that frame).
    """
    origin = cs.show.origin
    geo = GeoOrigin(origin.lat, origin.lon, origin.alt_amsl) if origin is not None else None
    out: dict[int, Vec3] = {}
    for v in views:
        if not v.online:
            continue
        if geo is not None and v.geo is not None:
            north = geodetic_to_local(geo, *v.geo)
            x, y, z = (float(c) for c in cs.axes.from_north(north))
            out[v.sysid] = (x, y, z)
        elif v.pos is not None:
            out[v.sysid] = v.pos
    return out


class Rejected(Exception):
    """Bad input: carries every finding (HTTP 422)."""

    def __init__(self, message: str, findings: list[Finding]) -> None:
        super().__init__(message)
        self.message = message
        self.findings = findings


class Conflict(Exception):
    """The request is valid but the fleet's state forbids it (HTTP 409): ``message``, and
    what it names where there is more to say."""

    def __init__(
        self,
        message: str,
        *,
        refused: dict[int, str] | None = None,
        not_ready: dict[int, str] | None = None,
        start_at: float | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.refused = refused
        """sysid → why it refused a load"""
        self.not_ready = not_ready
        """sysid → why it cannot start"""
        self.start_at = start_at
        """the start that stands (UTC seconds)"""

    def body(self) -> dict[str, object]:
        """The 409's JSON detail: the message and each field that is set."""
        out: dict[str, object] = {"message": self.message}
        if self.refused is not None:
            out["refused"] = {str(k): v for k, v in sorted(self.refused.items())}
        if self.not_ready is not None:
            out["not_ready"] = {str(k): v for k, v in self.not_ready.items()}
        if self.start_at is not None:
            out["start_at"] = self.start_at
        return out


class NotFound(Exception):
    pass


class _StartRun:
    """One start request in progress, from its arrival until its delivery ends: a hold,
    land, rtl or abort adds its targets to ``cancelled`` before it sends anything, and the
    start is sent to none of them from then on. (A hold, land, rtl or abort in progress
    is tracked the same way: a later one overtakes it for its targets.)"""

    def __init__(self) -> None:
        self.cancelled: set[int] = set()
        self.fleet_wide = False
        """a fleet-wide stop arrived: the start is off altogether"""

    def __contains__(self, sysid: object) -> bool:
        """Whether the start may no longer be sent to ``sysid``."""
        return self.fleet_wide or sysid in self.cancelled


@dataclass(frozen=True)
class Uploaded:
    record: ShowRecord
    admitted: Admitted


_blob = encode_show_blob


class GcsService:
    def __init__(
        self,
        settings: Settings,
        store: Store,
        registry: FleetRegistry,
        link: FleetLink,
        now: Callable[[], float] = time.time,
    ) -> None:
        self.settings = settings
        self.store = store
        self.registry = registry
        self.link = link
        self.now = now
        self._compiled: OrderedDict[str, CompiledShow] = OrderedDict()
        self._lock = asyncio.Lock()
        self._starts: set[_StartRun] = set()
        self._stops: dict[_StartRun, None] = {}
        """hold/land/rtl/abort requests in progress, oldest first (``cancelled``: the
        vehicles a later one overtook it for)"""
        self._assign_ids: dict[int, str] = {}
        """sysid → the ack id of its current assignment (what its telemetry must report)"""

    # -- shows ----------------------------------------------------------------
    async def upload(self, data: bytes, filename: str) -> Uploaded:
        adm = await asyncio.to_thread(admit, data, filename)
        if adm.show is None or adm.errors:
            raise Rejected("show rejected", adm.errors or adm.findings)
        show = adm.show
        canonical = show.model_dump_json().encode()
        sha = show_digest(canonical)
        rec = ShowRecord(
            id=secrets.token_hex(6),
            name=show.name,
            drones=show.drones,
            duration=float(show.duration),
            created=self.now(),
            filename=filename,
            sha256=sha,
            format=adm.format,
            warnings=adm.warnings,
            notes=adm.notes,
        )
        await asyncio.to_thread(self.store.add_show, rec, data, canonical)
        return Uploaded(rec, adm)

    async def get(self, show_id: str) -> ShowRecord:
        rec = await asyncio.to_thread(self.store.get_show, show_id)
        if rec is None:
            raise NotFound(show_id)
        return rec

    async def compiled(self, show_id: str) -> CompiledShow:
        cs = self._compiled.get(show_id)
        if cs is None:
            data = await asyncio.to_thread(self.store.show_bytes, show_id)
            if data is None:
                raise NotFound(show_id)
            cs = await asyncio.to_thread(lambda: compile_show(parse_show(data)))
            self._compiled[show_id] = cs
            while len(self._compiled) > 4:
                self._compiled.popitem(last=False)
        self._compiled.move_to_end(show_id)
        return cs

    async def delete(self, show_id: str) -> None:
        # under the lock: a load of this show cannot run between the check and the delete
        # (it would point the plan at a deleted show), and the store refuses a loaded show
        # in the same transaction as the delete
        async with self._lock:
            outcome = await asyncio.to_thread(self.store.delete_show, show_id)
            if outcome == "loaded":
                raise Conflict("show is loaded on the fleet; load another show first")
            if outcome == "missing":
                raise NotFound(show_id)
            self._compiled.pop(show_id, None)
            await self.link.unretain(Topics.show(show_id))

    # -- fleet plan -----------------------------------------------------------
    async def plan(self) -> FleetPlan:
        return await asyncio.to_thread(self.store.plan)

    def _retained_for(
        self, plan: FleetPlan, rec: ShowRecord, canonical: bytes
    ) -> dict[int, Outgoing]:
        assert plan.show_id is not None
        assert plan.neighbour_key is not None
        out: dict[int, Outgoing] = {}
        self._assign_ids = {}
        fleet = self.settings.fleet
        keys = fleet.keys() if fleet is not None else {}
        for slot, sysid in plan.assignment.items():
            aid = _assign_ack_id(plan.neighbour_key, slot, sysid)
            nk, wrapped = plan.neighbour_key, False
            if sysid in keys:  # never in clear on a retained topic: wrapped for its vehicle
                nk = wrap_key(keys[sysid], aid, bytes.fromhex(nk)).hex()
                wrapped = True
            a = Assignment(
                id=aid,
                sysid=sysid,
                show_id=plan.show_id,
                sha256=rec.sha256,
                slot=slot,
                neighbour_key=nk,
                key_wrapped=wrapped,
            )
            out[sysid] = (Topics.vehicle(sysid, "assign"), a.encode(), a.id, True)
            self._assign_ids[sysid] = a.id
        return out

    async def _plan_messages(self, plan: FleetPlan) -> dict[str, bytes]:
        """The retained messages that hold ``plan`` (its show, then each vehicle's
        assignment), topic → payload; none without a show. Sets ``_assign_ids``."""
        self._assign_ids = {}
        if plan.show_id is None:
            return {}
        rec = await asyncio.to_thread(self.store.get_show, plan.show_id)
        canonical = await asyncio.to_thread(self.store.show_bytes, plan.show_id)
        if rec is None or canonical is None:
            return {}
        out = {Topics.show(rec.id): _blob(rec.id, rec.sha256, canonical)}
        for topic, payload, _, _ in self._retained_for(plan, rec, canonical).values():
            out[topic] = payload
        return out

    async def restore(self) -> None:
        """After a restart: hold the loaded show's retained messages again."""
        plan = await self.plan()
        self.link._retained.update(await self._plan_messages(plan))

    async def _started_and_running(self, plan: FleetPlan) -> bool:
        """Whether ``plan`` has a start time standing and its show's planned end is ahead."""
        if plan.start_at is None or plan.show_id is None:
            return False
        rec = await asyncio.to_thread(self.store.get_show, plan.show_id)
        return self.now() < plan.start_at + (rec.duration if rec else 0.0)

    async def load(
        self, show_id: str, explicit: dict[int, int] | None
    ) -> tuple[FleetPlan, Delivery]:
        async with self._lock:
            rec = await self.get(show_id)
            old = await self.plan()
            if await self._started_and_running(old):
                raise Conflict("a started show is still running; land or abort it first")
            if explicit is not None:
                problems = check_explicit(rec.drones, explicit)
                if problems:
                    raise Rejected("bad assignment", [_problem(p) for p in problems])
                mapping = dict(explicit)
            else:
                cs = await self.compiled(show_id)
                vehicles = _positions_in(cs, self.registry.views())
                try:
                    mapping = auto_assign(cs.homes, vehicles)
                except (Refusal, ValueError) as exc:  # ValueError: scipy's solver refusing
                    raise Conflict(str(exc)) from None
            plan = FleetPlan(show_id, mapping, secrets.token_hex(32), None)
            assert plan.neighbour_key is not None
            await asyncio.to_thread(self.store.set_plan, show_id, mapping, plan.neighbour_key)
            canonical = await asyncio.to_thread(self.store.show_bytes, show_id)
            assert canonical is not None
            for sysid in set(old.assignment.values()) - set(mapping.values()):
                await self.link.unretain(Topics.vehicle(sysid, "assign"))
            if old.show_id and old.show_id != show_id:
                await self.link.unretain(Topics.show(old.show_id))
            await self.link.retain(Topics.show(show_id), _blob(show_id, rec.sha256, canonical))
            out = self._retained_for(plan, rec, canonical)
            s = self.settings
            delivery = await self.link.deliver(out, s.ack_timeout_s, s.retry_s)
            if mapping and len(delivery.refused) == len(mapping):
                # Every vehicle said no (in the air, or between a start and its take-off):
                # each still holds what it had, so the plan it refused must not replace the
                # one the fleet flies — a start would then be refused by every vehicle.
                await self._put_back(old, plan)
                raise Conflict(
                    f"every vehicle refused the load; the fleet plan is unchanged "
                    f"(loaded: {old.show_id})",
                    refused=delivery.refused,
                )
            return plan, delivery

    async def _put_back(self, old: FleetPlan, refused: FleetPlan) -> None:
        """Undo a load: the stored plan and the retained messages are ``old``'s again."""
        await asyncio.to_thread(self.store.put_plan, old)
        for sysid in set(refused.assignment.values()) - set(old.assignment.values()):
            await self.link.unretain(Topics.vehicle(sysid, "assign"))
        if refused.show_id != old.show_id:
            assert refused.show_id is not None
            await self.link.unretain(Topics.show(refused.show_id))
        for topic, payload in (await self._plan_messages(old)).items():
            await self.link.retain(topic, payload)

    async def start(self, show_id: str, at_utc: float) -> tuple[FleetPlan, Delivery]:
        # registered before waiting for the lock: a stop sent while this request waits
        # (behind a load) or prepares cancels it as surely as one sent while it re-sends
        run = _StartRun()
        self._starts.add(run)
        try:
            async with self._lock:
                return await self._start(run, show_id, at_utc)
        finally:
            self._starts.discard(run)

    async def _start(
        self, run: _StartRun, show_id: str, at_utc: float
    ) -> tuple[FleetPlan, Delivery]:
        if run.fleet_wide:  # a fleet-wide stop came while this waited for its turn
            raise Conflict("start called off: a fleet-wide stop command came in meanwhile")
        plan = await self.plan()
        if plan.show_id != show_id:
            await self.get(show_id)  # an unknown id is a 404, not "not loaded"
            raise Conflict(f"show {show_id} is not loaded (loaded: {plan.show_id})")
        if await self._started_and_running(plan):
            # A start stands (a double click's second request passes the readiness check
            # on telemetry sampled before the vehicles took the first): a new time would
            # replace the one they fly and reach any vehicle that missed the first start.
            raise Conflict(
                "the show is already started; land, rtl or abort it first",
                start_at=plan.start_at,
            )
        if at_utc <= self.now():
            raise Rejected("start time is in the past", [_problem("at: in the past")])
        sysids = sorted(plan.assignment.values())
        slots = {v: k for k, v in plan.assignment.items()}
        bad = self.registry.not_ready(
            sysids, show_id, self.settings.clock_bound_ms, slots, self._assign_ids
        )
        if bad:
            raise Conflict(
                f"{len(bad)} of {len(sysids)} vehicles not ready",
                not_ready=bad,
            )
        await asyncio.to_thread(self.store.set_start, at_utc)
        if run.fleet_wide:  # a fleet-wide stop came in meanwhile (it may have cleared first)
            await asyncio.to_thread(self.store.clear_start, at_utc)
            raise Conflict("start called off: a fleet-wide stop command came in meanwhile")
        plan = await self.plan()
        cmd_id = new_ack_id("start")
        delivery = await self._send(
            sysids, "start", cmd_id, show_id=show_id, at_utc=at_utc, cancelled=run
        )
        if len(delivery.refused) == len(sysids):
            # every vehicle refused it (pre-flight failed, ...): nothing flies at this time,
            # so it neither blocks a load until its end nor a start given again
            await asyncio.to_thread(self.store.clear_start, at_utc)
        return plan, delivery

    async def command(self, kind: CommandKind, sysid: int | None = None) -> Delivery:
        """A hold, land, rtl or abort for one vehicle or the fleet.

        Before anything is sent, every start in progress stops sending to the vehicles
        concerned (a vehicle that missed the start's first copy must not get the stop and
        then a start re-sent after it), and a fleet-wide one calls a start still being
        prepared off; an earlier hold, land, rtl or abort still being re-sent stops going to
        them too (the last command sent is the one a vehicle runs last). A fleet-wide
        land, rtl or abort that reached every assigned vehicle ends the show: its start
        time is cleared, so another show may be loaded."""
        for run in self._starts:  # before the first await: nothing is sent in between
            if sysid is None:
                run.fleet_wide = True
            else:
                run.cancelled.add(sysid)
        # registered before the first await too: a stop issued after this one overtakes it
        # even where it gets its targets first, and this one overtakes only earlier ones
        older = list(self._stops)
        mine = _StartRun()
        self._stops[mine] = None
        try:
            return await self._command(kind, sysid, older, mine)
        finally:
            del self._stops[mine]

    async def _command(
        self, kind: CommandKind, sysid: int | None, older: list[_StartRun], mine: _StartRun
    ) -> Delivery:
        plan = await self.plan()
        if sysid is None:
            assigned = set(plan.assignment.values())
            targets = sorted(assigned | set(self.registry.sysids(seen_within_s=RECENT_S)))
        else:
            if sysid not in plan.assignment.values() and self.registry.get(sysid) is None:
                raise NotFound(str(sysid))
            targets = [sysid]
        # An earlier stop still being re-sent to these vehicles goes to them no more (before
        # this one's first copy): one that missed its first copy would run it after this one,
        # e.g. a hold re-sent after a land stops the descent and hovers (the land acked).
        for run in older:
            run.cancelled.update(targets)
        delivery = await self._send(
            targets, kind, new_ack_id(kind), show_id=plan.show_id, cancelled=mine
        )
        if sysid is None and plan.start_at is not None:
            assigned = set(plan.assignment.values())
            reached = set(delivery.acked) | set(delivery.refused)
            if kind != "hold" and assigned <= reached:
                # every vehicle of the show has it; one that did not answer may still fly
                # the show, so then the start time stands (a load waits for its end)
                await asyncio.to_thread(self.store.clear_start, plan.start_at)
            elif (
                kind == "hold"
                and assigned
                and all(delivery.notes.get(s) == START_CANCELLED for s in assigned)
            ):
                # a hold before anybody armed called the start off on every vehicle: all
                # are loaded on the ground, and the operator may start again
                await asyncio.to_thread(self.store.clear_start, plan.start_at)
        return delivery

    async def _send(
        self,
        sysids: list[int],
        kind: CommandKind,
        base_id: str,
        show_id: str | None = None,
        at_utc: float | None = None,
        cancelled: Container[int] = (),
    ) -> Delivery:
        s = self.settings
        issued = self.now()
        out: dict[int, Outgoing] = {}
        for sysid in sysids:
            c = Command(
                id=f"{base_id}.{sysid}",
                kind=kind,
                show_id=show_id,
                at_utc=at_utc,
                issued_utc=issued,
                # the agent runs no copy past the moment this delivery stops waiting for it
                expires_utc=issued + s.ack_timeout_s,
            )
            out[sysid] = (Topics.vehicle(sysid, "cmd"), c.encode(), c.id, False)
        return await self.link.deliver(out, s.ack_timeout_s, s.retry_s, cancelled)


def _assign_ack_id(neighbour_key: str, slot: int, sysid: int) -> str:
    """The ack id of one vehicle's assignment: new with every load (each load draws a new
    neighbour key), the same for the same plan after a restart. A restarted GCS that
    re-publishes the plan it had with new ids made every agent take it for a new load: on
    the ground each loaded its show again, in the air each refused it (logged as a refused
    load) — the embedded broker hands a reconnecting agent its retained show after its
    assignment. With the same ids an agent answers its earlier answer."""
    digest = hashlib.sha256(f"{neighbour_key}:{slot}:{sysid}".encode()).hexdigest()
    return new_ack_id("load", digest[:12])


def _problem(text: str) -> Finding:
    return finding("request", text, text.partition(": ")[0])
