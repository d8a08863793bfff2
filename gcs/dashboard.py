"""The live dashboard: static files under ``/static``, the page at ``/``, two read routes and
the preview of a show file that is not stored (a rejected upload's).

The page is plain HTML, CSS and JavaScript modules shipped as package data in
``gcs/static`` (no build step, no CDN). ``mount_dashboard(app)`` is the only hook.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Depends, FastAPI, Query, Request
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field

from gcs.admission import Finding, admit, finding
from gcs.api_shows import read_capped
from gcs.auth import require_read, require_write
from gcs.schemas import Samples, error_responses
from gcs.service import GcsService, Rejected
from shared.show import compile_show

__all__ = ["STATIC_DIR", "AxesOut", "PlanOut", "UploadPreview", "mount_dashboard"]

STATIC_DIR = Path(__file__).with_name("static")

router = APIRouter(tags=["dashboard"], responses=error_responses(401))


class PlanOut(BaseModel):
    """What the fleet is set up to fly, with the GCS clock to align timelines."""

    show_id: str | None
    start_at: float | None = Field(description="UTC seconds since the epoch, once started")
    assignment: dict[str, int] = Field(description="slot → sysid")
    server_time: float = Field(description="the GCS clock, UTC seconds since the epoch")


class AxesOut(BaseModel):
    show_id: str
    heading_deg: float = Field(
        description="the show frame's x axis, degrees clockwise from true north"
    )


class UploadPreview(Samples):
    """The samples of a show file that is not stored, with what admission found in it."""

    show_id: None = None
    heading_deg: float = Field(
        description="the show frame's x axis, degrees clockwise from true north"
    )
    findings: list[Finding]


@router.get("/dashboard/plan", dependencies=[Depends(require_read)])
async def dashboard_plan(request: Request) -> PlanOut:
    """What the fleet is set up to fly, with the GCS clock (UTC seconds) to align timelines."""
    svc: GcsService = request.app.state.gcs
    plan = await svc.plan()
    return PlanOut(
        show_id=plan.show_id,
        start_at=plan.start_at,
        assignment={str(k): v for k, v in sorted(plan.assignment.items())},
        server_time=svc.now(),
    )


@router.get(
    "/dashboard/shows/{show_id}/axes",
    dependencies=[Depends(require_read)],
    responses=error_responses(404),
)
async def dashboard_axes(show_id: str, request: Request) -> AxesOut:
    """The show frame's heading (its x axis, degrees clockwise from true north; y is 90°
    clockwise from x), so the page can draw show-frame positions north-up, east-right."""
    svc: GcsService = request.app.state.gcs
    cs = await svc.compiled(show_id)
    return AxesOut(show_id=show_id, heading_deg=cs.axes.heading_deg)


@router.post(
    "/dashboard/preview",
    dependencies=[Depends(require_write)],
    responses={413: {"description": "over the size cap"}, 422: {"description": "no show"}},
)
async def dashboard_preview(
    request: Request,
    filename: str = "upload.json",
    frames: Annotated[int, Query(ge=2, le=500)] = 200,
) -> UploadPreview:
    """Sampled positions of a show file sent as the body (raw bytes, as ``POST /shows``
    takes them), stored nowhere: a rejected upload's, so the page can jump to the drones
    and times its findings name. The body of ``GET /shows/{id}/preview`` (``t`` [s],
    ``pos`` [m] in the show frame, ``colors`` RGB 0..255) with ``show_id`` null, plus the
    show frame's ``heading_deg`` and the admission ``findings``. A file that does not
    parse into a show is a 422 with its findings (nothing to preview)."""
    svc: GcsService = request.app.state.gcs
    cap = svc.settings.max_upload_bytes
    body = await read_capped(request, cap, svc.settings.upload_idle_s)
    adm = await asyncio.to_thread(admit, body, filename)
    if adm.show is None:
        raise Rejected("show cannot be previewed", adm.errors or adm.findings)
    show = adm.show

    def sample() -> UploadPreview:
        cs = compile_show(show)
        t = np.linspace(0.0, cs.duration, frames)
        return UploadPreview(
            t=t.tolist(),
            pos=np.round(cs.sample(t).pos, 2).tolist(),
            colors=cs.colors(t).tolist(),
            heading_deg=cs.axes.heading_deg,
            findings=adm.findings,
        )

    try:
        return await asyncio.to_thread(sample)
    except ValueError as exc:  # parsed, yet not a trajectory the evaluator can sample
        raise Rejected(
            "show cannot be previewed", [finding("preview", f"cannot sample the show: {exc}")]
        ) from None


def mount_dashboard(app: FastAPI) -> None:
    """Serve the dashboard at ``/`` (assets under ``/static``) and its routes under /api/v1."""
    app.include_router(router, prefix="/api/v1")
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="dashboard-static")

    @app.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})
