"""The live dashboard: static files under ``/static``, the page at ``/`` and two read routes.

The page is plain HTML, CSS and JavaScript modules shipped as package data in
``gcs/static`` (no build step, no CDN). ``mount_dashboard(app)`` is the only hook.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from gcs.auth import require_read
from gcs.service import GcsService

__all__ = ["STATIC_DIR", "mount_dashboard"]

STATIC_DIR = Path(__file__).with_name("static")

router = APIRouter(tags=["dashboard"])


@router.get("/dashboard/plan", dependencies=[Depends(require_read)])
async def dashboard_plan(request: Request) -> dict[str, Any]:
    """What the fleet is set up to fly, with the GCS clock (UTC seconds) to align timelines."""
    svc: GcsService = request.app.state.gcs
    plan = await svc.plan()
    return {
        "show_id": plan.show_id,
        "start_at": plan.start_at,
        "assignment": {str(k): v for k, v in sorted(plan.assignment.items())},
        "server_time": svc.now(),
    }


@router.get("/dashboard/shows/{show_id}/axes", dependencies=[Depends(require_read)])
async def dashboard_axes(show_id: str, request: Request) -> dict[str, Any]:
    """The show frame's heading (its x axis, degrees clockwise from true north; y is 90°
    clockwise from x), so the page can draw show-frame positions north-up, east-right."""
    svc: GcsService = request.app.state.gcs
    cs = await svc.compiled(show_id)
    return {"show_id": show_id, "heading_deg": cs.axes.heading_deg}


def mount_dashboard(app: FastAPI) -> None:
    """Serve the dashboard at ``/`` (assets under ``/static``) and its plan route under /api/v1."""
    app.include_router(router, prefix="/api/v1")
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="dashboard-static")

    @app.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})
