"""Routes under /api/v1/fleet and the /api/v1/telemetry socket."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Response, WebSocket, WebSocketDisconnect

from gcs.api_shows import Svc
from gcs.auth import require_read, require_write, token_ok
from gcs.fleet import VehicleView
from gcs.schemas import DeliveryOut
from gcs.service import GcsService, NotFound
from shared.fleet_protocol import CommandKind

router = APIRouter(tags=["fleet"])
SysIdPath = Annotated[int, Path(ge=1, le=65535)]


@router.get("/fleet", response_model=list[VehicleView], dependencies=[Depends(require_read)])
async def get_fleet(svc: Svc) -> Response:
    """Every vehicle seen; the body is rebuilt at most 5 times a second (``age_s`` and
    ``online`` are as of that moment), so a poll costs no per-vehicle work."""
    return Response(svc.registry.fleet_json(), media_type="application/json")


@router.get("/fleet/{sysid}", response_model=VehicleView, dependencies=[Depends(require_read)])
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
        f"/fleet/{{sysid}}/{kind}",
        response_model=DeliveryOut,
        dependencies=[Depends(require_write)],
        name=f"vehicle_{kind}",
        summary=f"{kind} one vehicle",
    )
    async def one(sysid: SysIdPath, svc: Svc) -> DeliveryOut:
        return DeliveryOut.of(await svc.command(kind, sysid))


for _kind in ("hold", "land", "rtl", "abort"):
    _command_routes(_kind)


@router.websocket("/telemetry")
async def telemetry(ws: WebSocket) -> None:
    """Fleet state (the GET /fleet list) pushed at ``telemetry_hz``. Token: header or ?token=."""
    svc: GcsService = ws.app.state.gcs
    s = svc.settings
    header = ws.headers.get("authorization") or (
        f"Bearer {ws.query_params['token']}" if "token" in ws.query_params else None
    )
    if not s.open_reads and not token_ok(s.token, header):
        await ws.close(code=1008, reason="missing or wrong bearer token")
        return
    await ws.accept()
    try:
        while True:
            body = svc.registry.fleet_json().decode()
            await asyncio.wait_for(ws.send_text(body), 5)
            await asyncio.sleep(1.0 / s.telemetry_hz)
    except (WebSocketDisconnect, TimeoutError):
        return
