"""Routes under /api/v1/shows: upload, list, fetch, preview, delete, load, start."""

from __future__ import annotations

import asyncio
import re
from typing import Annotated, Any
from urllib.parse import quote

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import Message

from gcs.admission import finding
from gcs.auth import require_read, require_write
from gcs.schemas import (
    DeliveryOut,
    LoadRequest,
    LoadResult,
    Preview,
    ShowOut,
    StartRequest,
    StartResult,
    error_responses,
)
from gcs.service import GcsService, NotFound, Rejected

router = APIRouter(prefix="/shows", tags=["shows"], responses=error_responses(401))

_UPLOAD_DOC: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"type": "object"}},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {"file": {"type": "string", "format": "binary"}},
                    "required": ["file"],
                }
            },
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        },
    }
}


async def service(request: Request) -> GcsService:
    """The app's service (``async``: a plain function would run in the thread pool)."""
    svc: GcsService = request.app.state.gcs
    return svc


Svc = Annotated[GcsService, Depends(service)]


async def read_capped(request: Request, cap: int, idle_s: float) -> bytes:
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > cap:
        raise HTTPException(413, f"upload larger than the {cap}-byte cap")
    chunks: list[bytes] = []
    total = 0
    stream = request.stream()
    while True:
        # uvicorn has no body timeout: a client gone mid-upload (its link dropped, no
        # FIN) held the request open for ever
        try:
            async with asyncio.timeout(idle_s):
                chunk = await anext(stream, None)
        except TimeoutError:
            raise HTTPException(
                408,
                f"upload stalled: no data for {idle_s:g} s after {total} bytes",
                headers={"Connection": "close"},
            ) from None
        if chunk is None:
            break
        total += len(chunk)
        if total > cap:
            raise HTTPException(413, f"upload larger than the {cap}-byte cap")
        chunks.append(chunk)
    return b"".join(chunks)


async def _multipart_file(request: Request, body: bytes, cap: int) -> tuple[bytes, str]:
    sent = False

    async def receive() -> Message:
        nonlocal sent
        if sent:
            return {"type": "http.disconnect"}
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    replay = Request(request.scope, receive)
    try:
        form = await replay.form(max_files=1, max_fields=10, max_part_size=cap)
    except StarletteHTTPException as exc:  # starlette's 400 for a body it cannot parse
        raise Rejected(
            "multipart upload unreadable",
            [finding("structure.unreadable", f"multipart body: {exc.detail}")],
        ) from None
    try:
        f = form.get("file")
        if not isinstance(f, UploadFile):
            raise Rejected(
                "multipart upload needs a 'file' part",
                [finding("structure.unreadable", "multipart upload needs a 'file' part", "file")],
            )
        return await f.read(), f.filename or "upload"
    finally:
        await form.close()


@router.post(
    "",
    status_code=201,
    response_model=ShowOut,
    dependencies=[Depends(require_write)],
    openapi_extra=_UPLOAD_DOC,
    responses={413: {"description": "over the size cap"}, **error_responses(408, 422)},
)
async def upload_show(request: Request, svc: Svc, filename: str = "upload.json") -> ShowOut:
    cap = svc.settings.max_upload_bytes
    body = await read_capped(request, cap, svc.settings.upload_idle_s)
    ctype = request.headers.get("content-type", "")
    if ctype.startswith("multipart/form-data"):
        body, filename = await _multipart_file(request, body, cap)
    up = await svc.upload(body, filename)
    return ShowOut.of(up.record, None)


@router.get("", response_model=list[ShowOut], dependencies=[Depends(require_read)])
async def list_shows(svc: Svc) -> list[ShowOut]:
    plan = await svc.plan()
    recs = await asyncio.to_thread(svc.store.list_shows)
    return [ShowOut.of(r, plan.show_id) for r in recs]


@router.get(
    "/{show_id}",
    response_model=ShowOut,
    dependencies=[Depends(require_read)],
    responses=error_responses(404),
)
async def get_show(show_id: str, svc: Svc) -> ShowOut:
    plan = await svc.plan()
    return ShowOut.of(await svc.get(show_id), plan.show_id)


@router.get("/{show_id}/file", dependencies=[Depends(require_read)], responses=error_responses(404))
async def get_show_file(show_id: str, svc: Svc) -> Response:
    rec = await svc.get(show_id)
    data = await asyncio.to_thread(svc.store.show_bytes, show_id, "original")
    if data is None:
        raise NotFound(show_id)
    return Response(
        data,
        media_type="application/octet-stream",
        headers={"Content-Disposition": content_disposition(f"{rec.id}-{rec.filename}")},
    )


def content_disposition(name: str) -> str:
    """``attachment`` with the name as an ASCII ``filename`` (anything outside printable
    ASCII replaced by ``_``) and, where that lost something, the full name as an RFC 5987
    ``filename*`` (UTF-8, percent-encoded). Control characters (CR/LF), quotes and
    backslashes are dropped first. (Header values must be Latin-1: the raw name of a
    Cyrillic upload gave a 500.)"""
    clean = re.sub(r'[\x00-\x1f\x7f"\\]', "", name)
    ascii_name = re.sub(r"[^\x20-\x7e]", "_", clean)
    header = f'attachment; filename="{ascii_name}"'
    if ascii_name != clean:
        header += f"; filename*=UTF-8''{quote(clean, safe='')}"
    return header


@router.get(
    "/{show_id}/preview",
    response_model=Preview,
    dependencies=[Depends(require_read)],
    responses=error_responses(404),
)
async def preview_show(
    show_id: str, svc: Svc, frames: Annotated[int, Query(ge=2, le=500)] = 50
) -> Preview:
    cs = await svc.compiled(show_id)

    def sample() -> Preview:
        t = np.linspace(0.0, cs.duration, frames)
        pos = np.round(cs.sample(t).pos, 2)
        return Preview(
            show_id=show_id, t=t.tolist(), pos=pos.tolist(), colors=cs.colors(t).tolist()
        )

    return await asyncio.to_thread(sample)


@router.delete(
    "/{show_id}",
    status_code=204,
    dependencies=[Depends(require_write)],
    responses=error_responses(404, 409),
)
async def delete_show(show_id: str, svc: Svc) -> Response:
    await svc.delete(show_id)
    return Response(status_code=204)


@router.post(
    "/{show_id}/load",
    response_model=LoadResult,
    dependencies=[Depends(require_write)],
    responses=error_responses(404, 409, 422),
)
async def load_show(show_id: str, svc: Svc, body: LoadRequest | None = None) -> LoadResult:
    plan, delivery = await svc.load(show_id, body.assignment if body else None)
    return LoadResult(
        show_id=show_id,
        assignment={str(k): v for k, v in sorted(plan.assignment.items())},
        delivery=DeliveryOut.of(delivery),
    )


@router.post(
    "/{show_id}/start",
    response_model=StartResult,
    dependencies=[Depends(require_write)],
    responses=error_responses(404, 409, 422),
)
async def start_show(show_id: str, body: StartRequest, svc: Svc) -> StartResult:
    at = body.at.timestamp() if body.at is not None else svc.now() + float(body.in_s or 0)
    _, delivery = await svc.start(show_id, at)
    return StartResult(show_id=show_id, start_at=at, delivery=DeliveryOut.of(delivery))
