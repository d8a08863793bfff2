"""Bearer-token checks (constant-time) for HTTP routes and the telemetry socket."""

from __future__ import annotations

import hmac

from fastapi import HTTPException, Request, WebSocket

__all__ = ["require_read", "require_write", "token_ok"]


def token_ok(expected: str, header: str | None) -> bool:
    if not expected or not header:
        return False
    scheme, _, given = header.partition(" ")
    if scheme.lower() != "bearer":
        return False
    return hmac.compare_digest(given.strip().encode(), expected.encode())


def _check(request: Request | WebSocket) -> None:
    token: str = request.app.state.settings.token
    if not token_ok(token, request.headers.get("authorization")):
        raise HTTPException(
            401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"}
        )


# The dependencies are ``async def`` although they never await: FastAPI runs a plain
# ``def`` dependency in its thread pool: two thread hand-offs per GET /fleet, each of
# which, on a busy machine, waits for the worker thread and then the event loop to get
# a CPU again (issue 7: a large part of the request's tail latency under load).
async def require_write(request: Request) -> None:
    """Dependency of every mutating route."""
    _check(request)


async def require_read(request: Request) -> None:
    """Dependency of read routes: skipped when the GCS is configured with open reads."""
    if not request.app.state.settings.open_reads:
        _check(request)
