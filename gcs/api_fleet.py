"""Routes under /api/v1/fleet and the /api/v1/telemetry socket."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Response, WebSocket, WebSocketDisconnect

from gcs.api_shows import Svc
from gcs.auth import WS_PROTOCOL, require_read, require_write, token_ok, ws_authorization
from gcs.fleet import FleetRegistry, VehicleView
from gcs.schemas import DeliveryOut, error_responses
from gcs.service import GcsService, NotFound
from shared.fleet_protocol import CommandKind

__all__ = ["refresh_fleet_json", "router"]

router = APIRouter(tags=["fleet"], responses=error_responses(401))
SysIdPath = Annotated[int, Path(ge=1, le=65535)]


@router.get("/fleet", response_model=list[VehicleView], dependencies=[Depends(require_read)])
async def get_fleet(svc: Svc) -> Response:
    """Every vehicle seen; the body is rebuilt at most 5 times a second (``age_s`` and
    ``online`` are as of that moment), so a poll costs no per-vehicle work."""
    return Response(svc.registry.fleet_json(), media_type="application/json")


# ``{sysid:int}``: a path that is not a number (GET /fleet/land) is not this route, so a
# GET of a command's path is 405, not a 422 about a system id.
@router.get(
    "/fleet/{sysid:int}",
    response_model=VehicleView,
    dependencies=[Depends(require_read)],
    responses=error_responses(404),
)
async def get_vehicle(sysid: SysIdPath, svc: Svc) -> VehicleView:
    v = svc.registry.get(sysid)
    if v is None:
        raise NotFound(str(sysid))
    return v


def _command_routes(kind: CommandKind) -> None:
    @router.post(
        f"/fleet/{kind}",
        response_model=DeliveryOut,
        dependencies=[Depends(require_write)],
        name=f"fleet_{kind}",
        summary=f"{kind} every vehicle (acknowledged, re-sent until the deadline)",
    )
    async def fleet_wide(svc: Svc) -> DeliveryOut:
        return DeliveryOut.of(await svc.command(kind))

    @router.post(
        f"/fleet/{{sysid:int}}/{kind}",
        response_model=DeliveryOut,
        dependencies=[Depends(require_write)],
        responses=error_responses(404),
        name=f"vehicle_{kind}",
        summary=f"{kind} one vehicle",
    )
    async def one(sysid: SysIdPath, svc: Svc) -> DeliveryOut:
        return DeliveryOut.of(await svc.command(kind, sysid))


for _kind in ("hold", "land", "rtl", "abort"):
    _command_routes(_kind)


@router.websocket("/telemetry")
async def telemetry(ws: WebSocket) -> None:
    """Fleet state (the GET /fleet list) pushed at ``telemetry_hz``. Token: the
    Authorization header, or (browsers) the ``bearer.<base64url>`` subprotocol beside
    ``skyform.v1``; never the URL, which access logs print."""
    svc: GcsService = ws.app.state.gcs
    s = svc.settings
    if not s.open_reads and not token_ok(s.token, ws_authorization(ws)):
        await ws.close(code=1008, reason="missing or wrong bearer token")
        return
    offered = ws.scope.get("subprotocols", [])
    await ws.accept(subprotocol=WS_PROTOCOL if WS_PROTOCOL in offered else None)
    try:
        while True:
            body = svc.registry.fleet_json().decode()
            await asyncio.wait_for(ws.send_text(body), 5)
            await asyncio.sleep(1.0 / s.telemetry_hz)
    except (WebSocketDisconnect, TimeoutError):
        return


async def refresh_fleet_json(
    registry: FleetRegistry, chunk: int = 100, read_within_s: float = 2.0
) -> None:
    """Keep the GET /fleet body fresh off the request path, for the app's life.

    While someone read the body in the last ``read_within_s``, it is rebuilt every
    ``json_max_age_s`` in slices of ``chunk`` vehicles (~0.2 ms each) with an event-loop
    turn between them, so neither a request nor the telemetry ingest waits behind a
    whole 1000-vehicle build (2 ms, several times that when a busy machine takes the
    CPU away in the middle), and a request only returns bytes."""
    registry.json_refresher = True
    try:
        while True:
            due = registry.json_due_in(read_within_s)
            if due is None:
                await asyncio.sleep(registry.json_max_age_s)
            elif due > 0.0:
                await asyncio.sleep(due)
            else:
                for _ in registry.rebuild_json_steps(chunk):
                    await asyncio.sleep(0)
                # vehicles appearing one after another must not make this a busy loop
                # (a read still gets a new vehicle at once: it builds the body itself)
                await asyncio.sleep(registry.json_max_age_s / 10)
    finally:
        registry.json_refresher = False
