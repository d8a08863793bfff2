"""Bearer-token checks (constant-time) for HTTP routes and the telemetry socket."""

from __future__ import annotations

import base64
import binascii
import hmac
import logging
import re

from fastapi import HTTPException, Request, WebSocket

__all__ = [
    "WS_BEARER_PREFIX",
    "WS_PROTOCOL",
    "RedactTokens",
    "redact_query",
    "require_read",
    "require_write",
    "token_ok",
    "ws_authorization",
]

WS_PROTOCOL = "skyform.v1"
"""The telemetry socket's subprotocol, the one the server answers with."""
WS_BEARER_PREFIX = "bearer."
"""A browser cannot set headers on a WebSocket: it offers the token as a second
subprotocol, ``bearer.<base64url of the UTF-8 token, unpadded>`` (never in the URL,
which access logs print). The server never echoes that one back."""


def token_ok(expected: str, header: str | None) -> bool:
    if not expected or not header:
        return False
    scheme, _, given = header.partition(" ")
    if scheme.lower() != "bearer":
        return False
    return hmac.compare_digest(given.strip().encode(), expected.encode())


def ws_authorization(ws: WebSocket) -> str | None:
    """The telemetry socket's credentials as an Authorization header value: the header
    itself (API clients), else the ``bearer.…`` subprotocol (browsers)."""
    header = ws.headers.get("authorization")
    if header:
        return header
    for proto in ws.scope.get("subprotocols", []):
        if proto.startswith(WS_BEARER_PREFIX):
            b64 = proto[len(WS_BEARER_PREFIX) :]
            try:
                token = base64.urlsafe_b64decode(b64 + "=" * (-len(b64) % 4)).decode()
            except (binascii.Error, ValueError):
                return None
            return f"Bearer {token}"
    return None


_SECRET_PARAM = re.compile(r"(?i)([?&](?:token|access_token|password)=)[^&\s\"#]*")


def redact_query(text: str) -> str:
    """``text`` with the value of every ``token=`` (and the like) query parameter hidden."""
    return _SECRET_PARAM.sub(r"\1[redacted]", text)


class RedactTokens(logging.Filter):
    """Hides secrets in the query strings uvicorn logs: its access log prints every
    request's path with its query (``GET /?token=…`` when the dashboard is opened with
    its token), its error log every WebSocket's."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact_query(a) if isinstance(a, str) else a for a in record.args)
        if isinstance(record.msg, str):
            record.msg = redact_query(record.msg)
        return True


def _check(request: Request | WebSocket) -> None:
    token: str = request.app.state.settings.token
    if not token_ok(token, request.headers.get("authorization")):
        raise HTTPException(
            401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"}
        )


# The dependencies are ``async def`` although they never await: FastAPI runs a plain
# ``def`` dependency in its thread pool: two thread hand-offs per GET /fleet, each of
# which, on a busy machine, waits for the worker thread and then the event loop to get
# a CPU again: a large part of a request's tail latency under load.
async def require_write(request: Request) -> None:
    """Dependency of every mutating route."""
    _check(request)


async def require_read(request: Request) -> None:
    """Dependency of read routes: skipped when the GCS is configured with open reads."""
    if not request.app.state.settings.open_reads:
        _check(request)
