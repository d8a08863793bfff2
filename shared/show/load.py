"""Show text → validated :class:`Show`, with errors that name the field.

No file I/O here: paths are read at the edge (:mod:`sim.show_files`).
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError

from shared.errors import ShowError
from shared.show.model import Show

__all__ = ["MAX_SHOW_BYTES", "format_validation_error", "parse_show"]

MAX_SHOW_BYTES = 512 * 1024 * 1024


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            # Discriminated-union tags (e.g. 'knn') are not part of the user's path.
            if part in {"knn", "tree", "complete", "edges"}:
                continue
            out += f".{part}" if out else part
    return out


def format_validation_error(exc: ValidationError) -> list[str]:
    """One line per problem: ``field.path: message (got value)``."""
    lines = []
    for err in exc.errors(include_url=False):
        where = _loc(tuple(err["loc"]))
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        shown = ""
        if err["type"] not in {"missing"} and not isinstance(got, dict | list):
            shown = f" (got {got!r})"
        lines.append(f"{where}: {msg}{shown}" if where else f"{msg}{shown}")
    return lines


def parse_show(data: str | bytes | dict[str, Any], source: str = "<show>") -> Show:
    """Validate a show given as JSON text or an already-decoded object."""
    if isinstance(data, str | bytes):
        try:
            obj = json.loads(data)
        except json.JSONDecodeError as exc:
            raise ShowError(
                "not valid JSON", where=f"{source}:{exc.lineno}:{exc.colno}", why=exc.msg
            ) from None
        except UnicodeDecodeError as exc:
            raise ShowError("not UTF-8 text", where=source, why=str(exc)) from None
    else:
        obj = data
    if not isinstance(obj, dict):
        raise ShowError("a show must be a JSON object", where=source)
    try:
        return Show.model_validate(obj)
    except ValidationError as exc:
        details = format_validation_error(exc)
        raise ShowError(
            f"invalid show ({len(details)} problem{'s' if len(details) != 1 else ''})",
            where=source,
            details=details,
        ) from None
