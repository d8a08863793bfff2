"""The FastAPI app factory: ``create_app(settings)``; its lifespan owns broker, store and link."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import warnings
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from gcs import api_fleet, api_shows
from gcs.acks import AckTracker
from gcs.broker import EmbeddedBroker
from gcs.dashboard import mount_dashboard
from gcs.fleet import FleetRegistry
from gcs.mqtt import FleetLink
from gcs.service import Conflict, GcsService, NotFound, Rejected
from gcs.settings import Settings
from gcs.store import Store
from shared.command_auth import Sealer

__all__ = ["create_app"]

log = logging.getLogger("skyform.gcs")

_METHODS = ("GET", "POST", "PUT", "PATCH", "DELETE")


def create_app(settings: Settings) -> FastAPI:
    """A GCS app. Its lifespan starts the embedded broker (if asked), opens the database,
    restores the loaded show and runs the MQTT link; all stop when the app stops."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with contextlib.AsyncExitStack() as stack:
            if settings.mqtt.embedded:
                users = settings.fleet.password_hashes() if settings.fleet else None
                await stack.enter_async_context(
                    EmbeddedBroker(
                        settings.mqtt.host, settings.mqtt.port, users, settings.broker_listen
                    )
                )
            store = Store(settings.db)
            stack.callback(store.close)
            registry = FleetRegistry(now=_now, stale_s=settings.stale_s)
            fleet = settings.fleet
            if fleet is None:
                log.warning(
                    "no provisioned fleet (--fleet): the fleet link is open, commands unsealed"
                )
            link = FleetLink(
                settings.mqtt,
                registry,
                AckTracker(),
                settings.client_id,
                sealer=Sealer(fleet.keys()) if fleet is not None else None,
                now=_now,
                valid_s={"cmd": settings.seal_valid_s, "assign": settings.assign_valid_s},
            )
            svc = GcsService(settings, store, registry, link)
            await svc.restore()
            app.state.gcs = svc
            # Everything loaded so far (FastAPI, pydantic, numpy, the routes) lives as long
            # as the process: keep it out of the collector's full passes, which otherwise
            # stall every request and the telemetry ingest for ~90 ms every few seconds.
            with warnings.catch_warnings():
                # The forced pass finalises whatever this process leaked before (e.g. an
                # embedded amqtt 0.12 broker's streams after a GCS restart); those
                # ResourceWarnings belong to the leaker, not to this start-up.
                warnings.simplefilter("ignore", ResourceWarning)
                gc.collect()
            gc.freeze()
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(link.run(), name="gcs-mqtt-link"),
                    tg.create_task(api_fleet.refresh_fleet_json(registry), name="gcs-fleet-json"),
                ]
                try:
                    yield
                finally:
                    for task in tasks:
                        task.cancel()

    app = FastAPI(
        title="Skyform GCS",
        version="1",
        lifespan=lifespan,
        docs_url="/docs",
        openapi_url="/api/v1/openapi.json",
    )
    app.state.settings = settings
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.cors_origins),
            allow_methods=["*"],
            allow_headers=["*"],
        )
    app.include_router(api_shows.router, prefix="/api/v1")
    app.include_router(api_fleet.router, prefix="/api/v1")
    mount_dashboard(app)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes each bad input back; a body with 1e400 or NaN
        # (Python's JSON reader takes both) made that echo unencodable: a 500
        return JSONResponse({"detail": _finite(jsonable_encoder(exc.errors()))}, 422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        # FastAPI answers a JSON body its reader gives up on (nested 50 000 deep: a
        # RecursionError) with a bare 400; it is a malformed body like any other
        if exc.status_code == 400 and exc.__cause__ is not None:
            why = (
                "nested too deep to read"
                if isinstance(exc.__cause__, RecursionError)
                else f"unreadable ({type(exc.__cause__).__name__})"
            )
            err = {"type": "json_invalid", "loc": ["body"], "msg": f"JSON body {why}"}
            return JSONResponse({"detail": [err]}, 422)
        if exc.status_code == 405:
            # Starlette names the methods of the first route on the path only (for
            # OPTIONS /shows "GET", though POST is there too): every route's on it
            routes = request.app.router.routes
            allow = ", ".join(
                m
                for m in _METHODS
                if any(r.matches({**request.scope, "method": m})[0] is Match.FULL for r in routes)
            )
            return JSONResponse({"detail": exc.detail}, 405, headers={"Allow": allow})
        return await http_exception_handler(request, exc)

    @app.exception_handler(Rejected)
    async def _rejected(_: Request, exc: Rejected) -> JSONResponse:
        # findings are finite (shared.admission.findings), but a number this reply cannot
        # encode must give its 422, never a 500
        findings = [f.model_dump(mode="json") for f in exc.findings]
        body = {"message": exc.message, "findings": _finite(findings)}
        return JSONResponse({"detail": body}, 422)

    @app.exception_handler(Conflict)
    async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": exc.body()}, 409)

    @app.exception_handler(NotFound)
    async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": f"not found: {exc}"}, 404)

    return app


def _finite(value: Any) -> Any:
    """``value`` (decoded JSON) with every NaN or infinity written as a string ("inf")."""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _now() -> float:
    import time

    return time.time()
